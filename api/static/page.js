// The service's web page: a form built from the service's own OpenAPI schema (so it knows no
// family by name), results as tables and SVG plots drawn here, and the caller's jobs.
// Every request goes to this page's origin; the API key stays in the browser's session.
"use strict";

const page = { schema: null, examples: {}, gainNames: [], regionShape: {} };
const CONTROL_SIGNALS = ["u", "psi"]; // drawn on axes of their own
// the ordinate of a frequency series -> the constraint whose limit is a line on it
const LIMIT_OF = { gain: "oscillation index M", S: "Ms", T: "Mt", CS: "Mks" };
const TITLES = {
  step: "Step response", load: "Load step", setpoint: "Set-point step", sine: "Sine program",
  reference: "Reference tracking", frequency: "Frequency response",
  sensitivity: "Sensitivity |S|, |T|, |CS|", nyquist: "Nyquist",
};
const COLOURS = ["#2459c4", "#d1451b", "#067647", "#7a4cc2", "#b54708", "#0e7490"];

// ---------------------------------------------------------------- small helpers

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "text") node.textContent = value;
    else if (key === "class") node.className = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child);
  return node;
}

function fmt(value) {
  if (value === null || value === undefined) return "–";
  if (typeof value === "boolean") return value ? "yes" : "no";
  if (typeof value !== "number") return String(value);
  if (value === 0 || (Math.abs(value) >= 1e-3 && Math.abs(value) < 1e6)) {
    return String(Number(value.toPrecision(7)));
  }
  return value.toExponential(4);
}

function table(headings, rows) {
  const head = el("tr", {}, ...headings.map((h) => el("th", { text: h })));
  const body = rows.map((cells) => el("tr", {}, ...cells.map((c) =>
    c instanceof Node ? el("td", {}, c)
      : el("td", { class: typeof c === "number" ? "num" : "", text: fmt(c) }))));
  return el("table", {}, head, ...body);
}

function gainsText(gains) {
  return Object.entries(gains || {}).map(([k, x]) => `${k} ${fmt(x)}`).join(", ");
}

function statusBadge(status) {
  return el("span", { class: `status status-${status}`, text: status });
}

// ---------------------------------------------------------------- the service

function headers(extra = {}) {
  const key = document.getElementById("api-key").value.trim();
  return key ? { ...extra, Authorization: `Bearer ${key}` } : extra;
}

async function call(method, path, body, accept = "application/json") {
  const init = { method, headers: headers({ Accept: accept }) };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const data = accept === "application/json" ? await response.json().catch(() => null)
    : await response.text();
  return { ok: response.ok, status: response.status, data };
}

// ---------------------------------------------------------------- the schema

function resolve(schema) {
  while (schema && schema.$ref) schema = page.schema.components.schemas[schema.$ref.split("/").pop()];
  return schema || {};
}

// X from anyOf [X, null] (an optional field); other unions stay as they are
function unwrap(schema) {
  schema = resolve(schema);
  const options = (schema.anyOf || []).filter((s) => s.type !== "null");
  return options.length === 1 ? { ...resolve(options[0]), description: schema.description } : schema;
}

function tagged(schema) { // a discriminated union: its tag and variants
  if (!schema.oneOf || !schema.discriminator) return null;
  const variants = {};
  for (const [tag, ref] of Object.entries(schema.discriminator.mapping)) variants[tag] = resolve({ $ref: ref });
  return { tag: schema.discriminator.propertyName, variants };
}

function kindOf(schema) {
  if (schema.enum) return "choice";
  if (schema.type === "boolean") return "boolean";
  if (schema.type === "array") return "list";
  if (schema.type === "number" || schema.type === "integer") return "number";
  if (schema.type === "object" && schema.properties) return "object";
  if (schema.type === "object" && schema.additionalProperties) return "map";
  return "text"; // a union of a number and a word, such as b: 0.5 or "tuned"
}

// ---------------------------------------------------------------- the form

function describe(node, schema) {
  if (schema.description) node.title = schema.description;
  return node;
}

function inputFor(path, schema, value) {
  const kind = kindOf(schema);
  let input;
  if (kind === "choice" || kind === "boolean") {
    input = el("select", { name: path });
    const options = kind === "boolean" ? [true, false] : schema.enum;
    input.append(el("option", { value: "", text: schema.default !== undefined ? `(${schema.default})` : "" }));
    for (const option of options) input.append(el("option", { value: JSON.stringify(option), text: String(option) }));
    if (value !== undefined) input.value = JSON.stringify(value);
  } else {
    input = el("input", { name: path, type: "text", autocomplete: "off" });
    if (schema.default !== undefined && schema.default !== null) input.placeholder = String(schema.default);
    if (value !== undefined && value !== null) input.value = kind === "list" ? value.map((v) => JSON.stringify(v)).join(", ") : String(value);
  }
  input.dataset.kind = kind;
  return input;
}

function field(path, schema, value) {
  const name = path.split(".").pop();
  return describe(el("label", { class: "field" }, el("span", { class: "name", text: name }),
    inputFor(path, schema, value)), schema);
}

// the fields of an object schema under ``path``; ``skip``: the union tag drawn as a select
function renderObject(container, schema, path, value = {}, skip = null) {
  for (const [name, raw] of Object.entries(schema.properties || {})) {
    if (name === skip) continue;
    const sub = path ? `${path}.${name}` : name;
    const prop = unwrap(raw);
    const union = tagged(resolve(raw));
    if (union) container.append(renderUnion(sub, raw, union, value[name]));
    else if (kindOf(prop) === "object") {
      const box = describe(el("fieldset", { "data-path": sub }, el("legend", { text: name })), prop);
      renderObject(box, prop, sub, value[name] || {});
      container.append(box);
    } else if (kindOf(prop) === "map") container.append(renderMap(sub, prop, value[name] || {}));
    else container.append(field(sub, prop, value[name]));
  }
}

function renderUnion(path, raw, union, value = {}) {
  const box = describe(el("fieldset", { "data-path": path }, el("legend", { text: path.split(".").pop() })), resolve(raw));
  const select = el("select", { name: `${path}.${union.tag}`, class: "tag" });
  for (const tag of Object.keys(union.variants)) select.append(el("option", { value: tag, text: tag }));
  const current = value[union.tag] || Object.keys(union.variants)[0];
  select.value = current;
  const inner = el("div");
  const draw = (tag, v) => {
    inner.replaceChildren();
    renderObject(inner, union.variants[tag], path, v, union.tag);
  };
  select.addEventListener("change", () => {
    if (path === "system" && page.examples[select.value]) loadExample(select.value);
    else draw(select.value, {});
  });
  box.append(el("label", { class: "field" }, el("span", { class: "name", text: union.tag }), select), inner);
  draw(current, value);
  return box;
}

// a map keyed by gain (bounds, a start point): a field per gain the page knows of
function renderMap(path, schema, value) {
  const box = describe(el("fieldset", { "data-path": path, class: "map" }, el("legend", { text: path.split(".").pop() })), schema);
  const item = resolve(schema.additionalProperties);
  box.dataset.item = JSON.stringify(item); // for the gains a result makes known (offerGains)
  const names = [...new Set([...Object.keys(value), ...page.gainNames])];
  if (!names.length) box.append(el("p", { class: "muted", text: "the gains appear here after a first tune" }));
  for (const gain of names) box.append(field(`${path}.${gain}`, item, value[gain]));
  return box;
}

function drawForm(request) {
  const fields = document.getElementById("fields");
  fields.replaceChildren();
  const schema = resolve(page.schema.components.schemas.TuneRequest);
  const main = el("div");
  const more = el("details", {}, el("summary", { text: "scenarios, options, the article's design" }));
  for (const [name, raw] of Object.entries(schema.properties)) {
    const target = ["system", "objective", "constraints", "bounds"].includes(name) ? main : more;
    renderObject(target, { properties: { [name]: raw } }, "", request);
  }
  fields.append(main, more);
  const paths = document.getElementById("sweep-paths");
  paths.replaceChildren(...[...fields.querySelectorAll("input[data-kind=number]")].map((i) => el("option", { value: i.name })));
}

function loadExample(tag) {
  const { value, gains } = page.examples[tag];
  page.gainNames = gains;
  document.getElementById("example").value = tag;
  drawForm(structuredClone(value));
  drawGains({});
}

// the analyze fields: a field per gain, with the given values
function drawGains(values) {
  document.getElementById("gains").replaceChildren(
    ...page.gainNames.map((k) => field(`gains.${k}`, { type: "number" }, values[k])));
}

function parse(input) {
  const text = input.value.trim();
  if (input.classList.contains("tag")) return text;
  if (input.tagName === "SELECT") return JSON.parse(text);
  if (input.dataset.kind === "list") return parseList(text);
  // a number where it reads as one; anything else goes as typed, for the service to name
  return Number.isFinite(Number(text)) ? Number(text) : text;
}

// "1, 0.5" or "[1, 0.5]" -> [1, 0.5]; a word stays a word in its place ("1, x" -> [1, "x"]),
// so that the service names the bad item
function parseList(text) {
  try { return JSON.parse(text.startsWith("[") ? text : `[${text}]`); } catch { /* below */ }
  if (text.startsWith("[")) return text;
  return text.split(",").map((item) => {
    const word = item.trim();
    return word !== "" && Number.isFinite(Number(word)) ? Number(word) : word;
  });
}

function setPath(target, path, value) {
  const keys = path.split(".");
  const leaf = keys.pop();
  for (const key of keys) target = target[key] ??= {};
  target[leaf] = value;
}

// the request of the fields: unset fields keep the service's defaults
function collect(root) {
  const body = {};
  for (const input of root.querySelectorAll("[name]")) {
    if (input.value.trim() === "") continue;
    setPath(body, input.name, parse(input));
  }
  return body;
}

function tuneRequest() { return collect(document.getElementById("fields")); }

// ---------------------------------------------------------------- errors next to fields

function clearErrors() {
  for (const node of document.querySelectorAll(".field-error")) node.remove();
  for (const node of document.querySelectorAll("[aria-invalid]")) node.removeAttribute("aria-invalid");
}

// the input or fieldset nearest to an error's path (body.system.tau -> system.tau)
// (its node, the rest of the path below the node: an item of a list, say)
function placeOf(path, prefix) {
  let keys = path.replace(/^body\.?/, "").split(".").filter(Boolean);
  if (prefix.every((key, i) => keys[i] === key)) keys = keys.slice(prefix.length);
  for (let n = keys.length; n > 0; n--) {
    const name = keys.slice(0, n).join(".");
    const node = document.querySelector(`[name="${CSS.escape(name)}"]`)
      || document.querySelector(`[data-path="${CSS.escape(name)}"]`);
    if (node) return [node, keys.slice(n).join(".")];
  }
  return [null, ""];
}

// ``prefix``: where the form's request sits in the body (["requests", "0"] in a job)
function showProblem(problem, status, prefix = []) {
  const result = document.getElementById("result");
  const box = el("div", { class: "problem" });
  if (status === 401) box.append(el("p", { text: "This service needs an API key: enter it at the top of the page." }));
  const title = problem && problem.title ? `${status || ""} ${problem.title}`.trim() : `HTTP ${status}`;
  box.append(el("p", {}, el("strong", { text: title }), ` ${problem && problem.detail ? problem.detail : ""}`));
  const unplaced = [];
  for (const error of (problem && problem.errors) || []) {
    const [node, rest] = placeOf(error.path, prefix);
    if (!node) { unplaced.push(error); continue; }
    const text = rest ? `${rest}: ${error.message}` : error.message;
    const message = el("span", { class: "field-error", text, "data-error-path": error.path });
    if (node.tagName === "FIELDSET") node.querySelector("legend").after(message);
    else { node.setAttribute("aria-invalid", "true"); (node.closest(".field") || node.parentElement).append(message); }
  }
  if (unplaced.length) box.append(table(["field", "message"], unplaced.map((e) => [e.path, e.message])));
  result.replaceChildren(box);
  const first = document.querySelector(".field-error");
  if (first) first.scrollIntoView({ block: "center" });
}

// ---------------------------------------------------------------- plots (SVG)

const SVG = "http://www.w3.org/2000/svg";
function svg(tag, attrs = {}, text = null) {
  const node = document.createElementNS(SVG, tag);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, value);
  if (text !== null) node.textContent = text;
  return node;
}

function tickLabel(t) { // short: 0.5, 2000, 1e-4, 2.5e-5
  if (t === 0) return "0";
  const a = Math.abs(t);
  return a >= 1e-3 && a < 1e5 ? String(Number(t.toPrecision(4))) : Number(t.toPrecision(3)).toExponential().replace("+", "");
}

function ticks(lo, hi, log) {
  if (log) {
    const out = [];
    for (let e = Math.ceil(Math.log10(lo)); e <= Math.floor(Math.log10(hi)); e++) out.push(10 ** e);
    return out;
  }
  const raw = (hi - lo) / 5;
  const unit = 10 ** Math.floor(Math.log10(raw));
  const step = unit * ([1, 2, 5, 10].find((m) => m * unit >= raw) || 10);
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) out.push(Math.abs(t) < step * 1e-9 ? 0 : t);
  return out;
}

function extent(values, log) {
  const finite = values.filter((v) => Number.isFinite(v) && (!log || v > 0));
  if (!finite.length) return [0, 1];
  let lo = Math.min(...finite), hi = Math.max(...finite);
  if (lo === hi) { lo -= Math.abs(lo) * 0.1 || 1; hi += Math.abs(hi) * 0.1 || 1; }
  if (!log) { const pad = (hi - lo) * 0.05; lo -= pad; hi += pad; }
  return [lo, hi];
}

// lines: [{x, y, label, dashed}], hlines: [{y, label}], points: [{x, y, label, hollow}]
function plot({ title, xlabel, lines = [], hlines = [], points = [], circles = [], logx = false, square = false, xrange = null, yrange = null }) {
  const W = 420, H = square ? 360 : 230, L = 56, R = 10, T = 24, B = 34;
  const xs = lines.flatMap((l) => l.x).concat(points.map((p) => p.x));
  const ys = lines.flatMap((l) => l.y).concat(points.map((p) => p.y), hlines.map((h) => h.y));
  const [x0, x1] = xrange || extent(xs, logx);
  let [y0, y1] = yrange || extent(ys, false);
  if (square) { // one unit as long on both axes: a circle stays a circle
    const half = ((x1 - x0) * (H - T - B)) / (W - L - R) / 2, mid = (y0 + y1) / 2;
    [y0, y1] = [mid - half, mid + half];
  }
  const sx = (x) => L + (W - L - R) * (logx ? Math.log10(x / x0) / Math.log10(x1 / x0) : (x - x0) / (x1 - x0));
  const sy = (y) => H - B - (H - T - B) * (y - y0) / (y1 - y0);
  const root = svg("svg", { class: "plot", width: W, height: H, viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": title });
  const clipId = `clip${Math.random().toString(36).slice(2)}`;
  root.append(svg("clipPath", { id: clipId }));
  root.lastChild.append(svg("rect", { x: L, y: T, width: W - L - R, height: H - T - B }));
  const xticks = ticks(x0, x1, logx);
  xticks.forEach((t, i) => {
    root.append(svg("line", { class: "grid", x1: sx(t), x2: sx(t), y1: T, y2: H - B }));
    const label = logx ? `1e${Math.round(Math.log10(t))}` : tickLabel(t);
    if (!logx || xticks.length <= 7 || i % 2 === 0) {
      root.append(svg("text", { x: sx(t), y: H - B + 14, "text-anchor": "middle" }, label));
    }
  });
  for (const t of ticks(y0, y1, false)) {
    root.append(svg("line", { class: "grid", x1: L, x2: W - R, y1: sy(t), y2: sy(t) }));
    root.append(svg("text", { x: L - 4, y: sy(t) + 4, "text-anchor": "end" }, tickLabel(t)));
  }
  root.append(svg("rect", { class: "axis", x: L, y: T, width: W - L - R, height: H - T - B, fill: "none" }));
  root.append(svg("text", { x: (L + W - R) / 2, y: H - 4, "text-anchor": "middle" }, xlabel));
  const plotted = svg("g", { "clip-path": `url(#${clipId})` });
  root.append(plotted);
  for (const h of hlines) {
    plotted.append(svg("line", { class: "limit", x1: L, x2: W - R, y1: sy(h.y), y2: sy(h.y) }));
    const below = sy(h.y) - T < 14; // a label above a line at the top would be cut off
    plotted.append(svg("text", { x: W - R - 4, y: sy(h.y) + (below ? 12 : -3), "text-anchor": "end", fill: "#b42318" }, h.label));
  }
  for (const c of circles) {
    plotted.append(svg("ellipse", { class: "limit", fill: "none", cx: sx(c.x), cy: sy(c.y), rx: Math.abs(sx(c.x + c.r) - sx(c.x)), ry: Math.abs(sy(c.y + c.r) - sy(c.y)) }));
  }
  let legend = L; // the legend in a row above the axes, where it covers no line
  lines.forEach((line, i) => {
    const pts = line.x.map((x, j) => [x, line.y[j]]).filter(([x, y]) => Number.isFinite(y) && (!logx || x > 0));
    const colour = COLOURS[i % COLOURS.length];
    plotted.append(svg("polyline", { points: pts.map(([x, y]) => `${sx(x).toFixed(1)},${sy(y).toFixed(1)}`).join(" "), stroke: colour, class: line.dashed ? "baseline" : "" }));
    const label = `${line.dashed ? "- - " : "— "}${line.label}`;
    const width = 6.2 * label.length + 12;
    if (legend + width <= W) root.append(svg("text", { x: legend, y: T - 8, fill: colour }, label));
    legend += width; // (a legend too long for its row keeps its first entries)
  });
  for (const p of points) {
    plotted.append(svg("circle", { cx: sx(p.x), cy: sy(p.y), r: 4, fill: p.hollow ? "#fff" : "#d1451b", stroke: "#d1451b", "stroke-width": 1.5 }));
    if (p.label) plotted.append(svg("text", { x: sx(p.x) + 6, y: sy(p.y) - 6 }, p.label));
  }
  return el("figure", { class: "plot" }, el("figcaption", { text: title }), root);
}

function limitOf(result, name) {
  const report = (result.constraints || []).find((c) => c.name === name);
  return report && report.limit !== null ? report.limit : null;
}

// signals of like size share axes: each within 20 times the range of the largest on its
// axes (the largest group first, each in the series' own order)
function grouped(data, keys) {
  const range = (k) => { const y = data[k].filter(Number.isFinite); return Math.max(...y) - Math.min(...y); };
  const out = [];
  for (const k of [...keys].sort((p, q) => range(q) - range(p))) {
    const group = out.find((g) => range(k) >= 0.05 * range(g[0]));
    if (group) group.push(k); else out.push([k]);
  }
  return out.map((g) => keys.filter((k) => g.includes(k)));
}

// one series of the verification: time, frequency or Nyquist, by its abscissa
function seriesPlots(name, data, result, comparisons) {
  const [xkey, ...ykeys] = Object.keys(data);
  const title = TITLES[name] || name;
  if (xkey === "re") {
    const ms = limitOf(result, "Ms");
    const circles = ms ? [{ x: -1, y: 0, r: 1 / ms }] : [];
    return [plot({ title: ms ? `${title} (the Ms circle: centre −1, radius 1/Ms)` : title, xlabel: "Re L(jω)", square: true,
      xrange: [-3, 1], yrange: [-2.5, 1.5], circles, lines: [{ x: data.re, y: data.im, label: "L(jω)" }],
      points: [{ x: -1, y: 0, label: "−1", hollow: true }] })];
  }
  if (xkey === "w") {
    return grouped(data, ykeys).map((keys, i) => {
      const hlines = keys.map((k) => ({ y: limitOf(result, LIMIT_OF[k]), label: LIMIT_OF[k] })).filter((h) => h.y !== null);
      const lines = keys.map((k) => ({ x: data.w, y: data[k], label: k }));
      return plot({ title: i === 0 ? title : `${title}: ${keys.join(", ")}`, xlabel: "ω, rad/s", logx: true, lines, hlines });
    });
  }
  const t = data[xkey];
  const end = settled(ykeys.map((k) => data[k]), t);
  const xrange = end < t[t.length - 1] ? [t[0], end] : null;
  const axes = [...grouped(data, ykeys.filter((k) => !CONTROL_SIGNALS.includes(k))),
    ...grouped(data, ykeys.filter((k) => CONTROL_SIGNALS.includes(k)))];
  return axes.map((keys, i) => {
    const lines = keys.map((k) => ({ x: t, y: data[k], label: k }));
    if (i === 0) {
      for (const [label, other] of comparisons) { // the baselines' responses, dashed, beside the optimum
        const theirs = other && other[name];
        if (theirs) lines.push({ x: theirs[xkey], y: theirs[keys[0]], label: `${keys[0]}: ${label}`, dashed: true });
      }
    }
    return plot({ title: i === 0 ? title : `${title}: ${keys.join(", ")}`, xlabel: `${xkey}, s`, lines, xrange });
  });
}

// where a response has settled: past the last time any line is outside 1 % of its range
// around its final value, with room after it (a step's long horizon would hide the transient)
function settled(ordinates, t) {
  let last = 0;
  for (const y of ordinates) {
    const finite = y.filter(Number.isFinite);
    const span = Math.max(...finite) - Math.min(...finite);
    const final = y[y.length - 1];
    for (let i = y.length - 1; i >= 0; i--) {
      if (Math.abs(y[i] - final) > 0.01 * span) { last = Math.max(last, i); break; }
    }
  }
  const end = t[0] + 1.5 * (t[Math.min(last + 1, t.length - 1)] - t[0]);
  return Math.max(end, t[0] + 0.1 * (t[t.length - 1] - t[0]));
}

// the boundary curves of the stability region (for each η where there are several) and the
// tuned point, over the region's own ranges with a margin (a boundary on a range's end shows)
function regionPlot(region, gains) {
  const parts = region.regions || [region];
  const curves = parts.flatMap((r) => (r.curves || []).map((c) => ({ ...c, eta: r.eta })));
  const axes = curves.length ? Object.keys(curves[0]).filter((k) => Array.isArray(curves[0][k])).slice(0, 2) : [];
  if (axes.length < 2) return null;
  const [a, b] = axes;
  const several = parts.length > 1;
  const lines = curves.map((c) => ({ x: c[a], y: c[b], label: several ? `${c.kind} η=${fmt(c.eta)}` : c.kind }));
  const padded = (range) => range && [range[0] - 0.04 * (range[1] - range[0]), range[1] + 0.04 * (range[1] - range[0])];
  const figure = plot({ title: "Stability region and the tuned point", xlabel: a, lines,
    xrange: padded(region[`${a}_range`]), yrange: padded(region[`${b}_range`]),
    points: [{ x: gains[a], y: gains[b], label: `tuned (${a} ${fmt(gains[a])}, ${b} ${fmt(gains[b])})` }] });
  const description = parts[0].description || region.description;
  if (description) figure.append(el("p", { class: "muted caption", text: description }));
  return figure;
}

// ---------------------------------------------------------------- results

function renderResult(result, request) {
  const out = document.getElementById("result");
  out.replaceChildren();
  const status = result.status || (result.stable ? "stable" : "unstable");
  out.append(el("h2", {}, statusBadge(status), " ", result.system || ""));
  if (result.message) out.append(el("p", { class: "message", text: result.message }));
  if (result.gains && Object.keys(result.gains).length) {
    out.append(el("h3", { text: "Gains" }), table(["gain", "value"], Object.entries(result.gains)));
    offerGains(result.gains, result.system);
  }
  if (result.objective) {
    const entries = Object.entries(result.objective).filter(([k, v]) => k !== "name" && v !== null);
    out.append(el("h3", { text: `Objective: ${result.objective.name}` }), table(["", ""], entries));
  }
  if (result.constraints && result.constraints.length) {
    out.append(el("h3", { text: "Constraints" }), table(["constraint", "value", "", "limit", "active", "satisfied", "shadow price"],
      result.constraints.map((c) => [c.name, c.value, c.sense, c.limit, c.active, c.satisfied, c.shadow_price])));
  }
  const designs = [...(result.paper ? [result.paper] : []), ...(result.baselines || [])];
  if (designs.length && result.objective) {
    const row = (name, d) => [name, gainsText(d.gains),
      d.objective && d.objective.value, (d.constraints || []).every((c) => c.satisfied),
      d.verification ? d.verification.passed : null];
    out.append(el("h3", { text: "Beside the optimum" }), table(["design", "gains", "objective", "meets every limit", "verified"],
      [row("the optimum", result), ...designs.map((d) => row(d.name, d))]));
  }
  if (result.scenarios && result.scenarios.length) { // a robust result: each system at the gains
    out.append(el("h3", { text: "Each system at the tuned gains" }), table(["system", "objective", "meets every limit", "verified", "binds"],
      result.scenarios.map((c) => [c.scenario, c.objective && c.objective.value, c.constraints.every((r) => r.satisfied),
        c.verification ? c.verification.passed : null, c.binding])));
  }
  const v = result.verification;
  if (v) {
    out.append(el("h3", {}, "Verification ", statusBadge(v.passed ? "passed" : "failed")),
      table(["check", "passed", "claimed", "measured", "tolerance", "detail"],
        v.checks.map((c) => [c.name, c.passed, c.claimed, c.measured, c.tolerance, el("span", { class: "detail", text: c.detail })])));
    const plots = el("div", { class: "plots" });
    const comparisons = designs.map((d) => [d.name, d.verification && d.verification.series]);
    for (const [name, data] of Object.entries(v.series || {})) plots.append(...seriesPlots(name, data, result, comparisons));
    out.append(el("h3", { text: "Plots" }), plots);
    if (result.gains) addRegion(plots, request, result.gains);
  }
  if (result.solver) {
    const s = result.solver;
    out.append(el("p", { class: "muted", text: `solver: ${s.starts} start(s), ${s.iterations} iterations, ${s.exchange_rounds} exchange round(s); search ${fmt(s.solve_time)} s, verification ${fmt(s.verify_time)} s` }));
  }
}

// the stability region, where the family has one for these gains: its request takes them
// as `gains` (and η), or as fields of their own, or the family has none (learnt once a type)
async function addRegion(plots, request, gains) {
  if (!request || !request.system) return;
  const eta = request.constraints && request.constraints.eta;
  const shapes = [{ system: request.system, gains, eta }, { system: request.system, ...gains }];
  const type = request.system.type;
  const tried = type in page.regionShape ? [page.regionShape[type]] : [0, 1];
  for (const i of tried) {
    if (i === null) return;
    const answer = await call("POST", "/v1/stability-region", shapes[i]).catch(() => null);
    if (!answer || !answer.ok) continue;
    page.regionShape[type] = i;
    const figure = regionPlot(answer.data, gains);
    if (figure) plots.append(figure);
    return;
  }
  if (tried.length > 1) page.regionShape[type] = null;
}

// an answer's gains in the analyze fields (and a bounds field for each), when the answer is of
// the system in the form (an opened job item may be of another)
function offerGains(gains, system) {
  const form = document.querySelector('[name="system.type"]');
  if (form && system && form.value !== system) return;
  page.gainNames = Object.keys(gains);
  drawGains(gains);
  for (const map of document.querySelectorAll("#fields fieldset.map")) { // bounds: a field per gain
    const path = map.dataset.path;
    for (const gain of page.gainNames) {
      if (!map.querySelector(`[name="${CSS.escape(`${path}.${gain}`)}"]`)) {
        map.querySelector("p.muted")?.remove();
        map.append(field(`${path}.${gain}`, JSON.parse(map.dataset.item)));
      }
    }
  }
}

function busy(text) {
  clearErrors();
  document.getElementById("result").replaceChildren(el("p", { class: "muted", text }));
  for (const b of document.querySelectorAll("form button")) b.disabled = true;
}

function idle() { for (const b of document.querySelectorAll("form button")) b.disabled = false; }

let shown = 0; // the newest request drawing into #result: an older one's answer is dropped

// a request whose answer (or problem) is drawn into #result; ``prefix``: where the form's
// request sits in the body, for the errors' places
async function run(label, method, path, body, render, prefix = []) {
  const mine = ++shown;
  busy(label);
  try {
    const answer = await call(method, path, body);
    if (mine !== shown) return;
    if (answer.ok) render(answer.data);
    else showProblem(answer.data, answer.status, prefix);
  } catch (error) {
    if (mine === shown) showProblem({ title: "no answer", detail: String(error) }, 0);
  } finally {
    if (mine === shown) idle();
  }
}

function tune() {
  const request = tuneRequest();
  return run("tuning…", "POST", "/v1/tune", request, (r) => renderResult(r, request));
}

function analyze() {
  const request = tuneRequest();
  const gains = collect(document.getElementById("gains")).gains || {};
  const body = { system: request.system, objective: request.objective, constraints: request.constraints, gains };
  return run("analyzing…", "POST", "/v1/analyze", body, (r) => renderResult(r, body));
}

function sweepInput() {
  const path = document.querySelector("[name=path]").value.trim();
  return { path, values: parseList(document.querySelector("[name=values]").value.trim()) };
}

function sweep() {
  const { path, values } = sweepInput();
  const body = { base: tuneRequest(), path, values };
  return run(`sweeping ${path}…`, "POST", "/v1/tradeoff", body, renderSweep, ["base"]);
}

function renderSweep(curve) {
  const out = document.getElementById("result");
  const points = curve.points.map((p) => ({ x: p.value, y: p.objective ? p.objective.value : NaN, status: p.status, p }));
  const ok = points.filter((p) => Number.isFinite(p.y));
  out.replaceChildren(el("h2", { text: `Trade-off: the objective against ${curve.path}` }));
  if (ok.length) {
    out.append(plot({ title: `${ok[0].p.objective.name} against ${curve.path}`, xlabel: curve.path,
      lines: [{ x: ok.map((p) => p.x), y: ok.map((p) => p.y), label: ok[0].p.objective.name }],
      points: ok.map((p) => ({ x: p.x, y: p.y, hollow: p.status !== "optimal" })) }));
  }
  out.append(table([curve.path, "status", "objective", "gains", "shadow prices of the active limits"],
    points.map(({ x, y, status, p }) => [x, statusBadge(status), y,
      gainsText(p.gains),
      (p.constraints || []).filter((c) => c.active && c.shadow_price !== null).map((c) => `${c.name}: ${fmt(c.shadow_price)}`).join("; ")])));
}

// ---------------------------------------------------------------- jobs

function submitJob(body, prefix) {
  return run("submitting the job…", "POST", "/v1/jobs", body, (info) => {
    document.getElementById("result").replaceChildren(el("p", { text: `job ${info.id} queued: ${info.size} item(s)` }));
    listJobs();
  }, prefix);
}

const running = (job) => job.state === "queued" || job.state === "running";
let polling = null;

// the caller's jobs; while one runs, again after ``delay`` ms, each time a little later
async function listJobs(delay = 1500) {
  clearTimeout(polling);
  const list = document.getElementById("job-list");
  let answer;
  try {
    answer = await call("GET", "/v1/jobs?limit=20");
  } catch (error) {
    answer = { ok: false, data: { detail: `no answer: ${error}` } };
  }
  if (!answer.ok) {
    list.replaceChildren(el("tr", {}, el("td", { class: "problem", text: answer.data && answer.data.detail ? answer.data.detail : `HTTP ${answer.status}` })));
    return;
  }
  const jobs = answer.data.jobs;
  list.replaceChildren(...buildJobRows(jobs));
  if (jobs.some(running)) polling = setTimeout(() => listJobs(Math.min(1.5 * delay, 15000)), delay);
}

function buildJobRows(jobs) {
  const head = el("tr", {}, ...["job", "state", "progress", "items", "created", ""].map((h) => el("th", { text: h })));
  if (!jobs.length) return [head, el("tr", {}, el("td", { class: "muted", colspan: 6, text: "no jobs yet" }))];
  return [head, ...jobs.map((job) => {
    const actions = el("td");
    const button = (text, action) => {
      const b = el("button", { type: "button", class: "small", text });
      b.addEventListener("click", action);
      actions.append(b, " ");
    };
    button("results", () => openJob(job));
    button("NDJSON", () => download(job));
    if (running(job)) {
      button("cancel", () => call("DELETE", `/v1/jobs/${job.id}`).catch(() => null).then(() => listJobs()));
    }
    return el("tr", { "data-job": job.id },
      el("td", { class: "num", text: job.id.slice(0, 8) }), el("td", {}, statusBadge(job.state)),
      el("td", {}, el("progress", { value: job.progress, max: 1 }), ` ${Math.round(job.progress * 100)} %`),
      el("td", { text: `${job.counts.done} done, ${job.counts.failed} failed, of ${job.size}` }),
      el("td", { text: new Date(job.created * 1000).toLocaleString() }), actions);
  })];
}

function openJob(job) {
  return run("opening the job…", "GET", `/v1/jobs/${job.id}/results?limit=100`, undefined, (items) => {
    const out = document.getElementById("result");
    out.replaceChildren(el("h2", { text: `Job ${job.id.slice(0, 8)}: ${job.size} item(s)` }));
    const rows = items.items.map((item) => {
      const r = item.result;
      const open = el("button", { type: "button", class: "small", text: "open" });
      open.addEventListener("click", () => { shown++; renderResult(r, null); });
      return [item.index, statusBadge(r ? r.status : item.state), r && r.objective ? r.objective.value : null,
        r ? gainsText(r.gains) : (item.error || ""), r ? open : ""];
    });
    out.append(table(["item", "status", "objective", "gains", ""], rows));
    if (items.next_offset !== null) out.append(el("p", { class: "muted", text: "the first 100 items; the NDJSON download has them all" }));
  });
}

async function download(job) {
  let answer;
  try {
    answer = await call("GET", `/v1/jobs/${job.id}/results`, undefined, "application/x-ndjson");
  } catch {
    answer = { ok: false, status: 0, data: null };
  }
  if (!answer.ok) { shown++; showProblem({ title: "the download failed" }, answer.status); return; }
  const url = URL.createObjectURL(new Blob([answer.data], { type: "application/x-ndjson" }));
  const link = el("a", { href: url, download: `job-${job.id}.ndjson` });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000); // after the browser has taken it
}

// ---------------------------------------------------------------- start

async function start() {
  const key = document.getElementById("api-key");
  key.value = sessionStorage.getItem("tuner.api-key") || "";
  key.addEventListener("change", () => { sessionStorage.setItem("tuner.api-key", key.value.trim()); listJobs(); });
  const [schema, health] = await Promise.all([fetch("/openapi.json").then((r) => r.json()), fetch("/v1/health").then((r) => r.json())]);
  page.schema = schema;
  document.getElementById("version").textContent = `version ${health.version}`;
  const examples = schema.paths["/v1/tune"].post.requestBody.content["application/json"].examples || {};
  const select = document.getElementById("example");
  for (const [tag, example] of Object.entries(examples)) {
    page.examples[tag] = { value: example.value, gains: example["x-gains"] || [] };
    select.append(el("option", { value: tag, text: `${tag}: ${example.summary}` }));
  }
  select.addEventListener("change", () => loadExample(select.value));
  loadExample(Object.keys(examples)[0]);
  document.getElementById("analyze").addEventListener("click", analyze);
  document.getElementById("sweep").addEventListener("click", sweep);
  document.getElementById("submit-job").addEventListener("click", () => submitJob({ requests: [tuneRequest()] }, ["requests", "0"]));
  document.getElementById("sweep-job").addEventListener("click", () => {
    const { path, values } = sweepInput();
    submitJob({ sweep: { base: tuneRequest(), vary: { [path]: values } } }, ["sweep", "base"]);
  });
  document.getElementById("refresh-jobs").addEventListener("click", () => listJobs());
  document.getElementById("form").addEventListener("submit", (event) => { event.preventDefault(); tune(); });
  listJobs();
}

start();
