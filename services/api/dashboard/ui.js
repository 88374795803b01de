// Small DOM and formatting helpers. Text always goes in as text nodes, never as HTML.

/** h("a", {href: "#/", class: "x", onclick: fn}, "text", child, [more]) → element. */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (name.startsWith("on") && typeof value === "function") el.addEventListener(name.slice(2), value);
    else if (name === "dataset") Object.assign(el.dataset, value);
    else if (value === true) el.setAttribute(name, "");
    else el.setAttribute(name, String(value));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const child of children.flat(Infinity)) {
    if (child === undefined || child === null || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
}

export function replace(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

/** Numbers for people: integers with separators, others to 4 significant digits. */
export function num(x, digits = 4) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x)) return x.toLocaleString("en-US");
  if (x !== 0 && (Math.abs(x) < 1e-3 || Math.abs(x) >= 1e6)) return x.toExponential(digits - 1).replace("e", "e");
  return String(Number(x.toPrecision(digits)));
}

/** An {estimate, ci_low, ci_high} (or a plain number) as "estimate [low, high]". */
export function interval(value) {
  if (value && typeof value === "object" && "estimate" in value) {
    return h("span", { class: "interval" }, num(value.estimate),
      h("span", { class: "ci" }, ` [${num(value.ci_low)}, ${num(value.ci_high)}]`));
  }
  return num(value);
}

/** Any value of a report table cell, readable. */
export function cell(value) {
  if (value === null || value === undefined) return "–";
  if (typeof value === "number") return num(value);
  if (typeof value === "boolean") return value ? "yes" : "no";
  if (typeof value === "object" && "estimate" in value) return interval(value);
  if (typeof value === "object") return JSON.stringify(value);
  return String(value);
}

export function timeAgo(iso) {
  if (!iso) return "–";
  const seconds = (Date.now() - new Date(iso).getTime()) / 1000;
  if (seconds < 45) return "just now";
  if (seconds < 3600) return `${Math.round(seconds / 60)} min ago`;
  if (seconds < 86400) return `${Math.round(seconds / 3600)} h ago`;
  return new Date(iso).toLocaleDateString();
}

export function duration(startIso, endIso) {
  if (!startIso) return "–";
  const seconds = ((endIso ? new Date(endIso) : new Date()) - new Date(startIso)) / 1000;
  if (seconds < 60) return `${seconds.toFixed(seconds < 10 ? 1 : 0)} s`;
  if (seconds < 3600) return `${Math.floor(seconds / 60)} min ${Math.round(seconds % 60)} s`;
  return `${Math.floor(seconds / 3600)} h ${Math.round((seconds % 3600) / 60)} min`;
}

export const ACTIVE = new Set(["queued", "running"]);

export function badge(status) {
  return h("span", { class: `badge badge-${status}` }, status);
}

/** A bar for a 0..1 fraction with a caption. */
export function bar(fraction, caption, status = "running") {
  const pct = Math.max(0, Math.min(1, fraction || 0)) * 100;
  const fill = h("span", { class: `bar-fill bar-${status}` });
  fill.style.width = `${pct.toFixed(1)}%`;
  return h("div", { class: "progress" },
    h("span", { class: "bar", role: "progressbar", "aria-valuenow": pct.toFixed(0), "aria-valuemin": 0, "aria-valuemax": 100 }, fill),
    h("span", { class: "bar-caption" }, caption ?? `${pct.toFixed(0)} %`));
}

/** The API's {field, message, allowed} list as a table (empty when no errors). */
export function errorTable(detail, status) {
  if (!detail || !detail.length) return null;
  return h("div", { class: "errors", role: "alert" },
    h("p", {}, status ? `Refused (HTTP ${status}):` : "Refused:"),
    h("table", {},
      h("thead", {}, h("tr", {}, h("th", {}, "field"), h("th", {}, "problem"), h("th", {}, "allowed"))),
      h("tbody", {}, detail.map((d) => h("tr", { class: "error-row" },
        h("td", { class: "error-field" }, h("code", {}, d.field || "–")),
        h("td", { class: "error-message" }, d.message || ""),
        h("td", { class: "error-allowed" }, d.allowed || "–"))))));
}

export function section(title, attrs, ...children) {
  return h("section", { class: "card", ...attrs }, h("h2", {}, title), ...children);
}

const ENTITIES = { amp: "&", lt: "<", gt: ">", quot: '"', "#39": "'", "#x27": "'" };

function textOf(fragment) {
  return fragment.replace(/<[^>]*>/g, "").replace(/&(amp|lt|gt|quot|#39|#x27);/g, (_, e) => ENTITIES[e]).trim();
}

/** The SVG figures of a report.html, each with the heading before it, as data: images
 * (no script in an image runs). Read as text: parsing the page would apply its styles. */
export function figuresOf(html) {
  const out = [];
  for (const match of html.matchAll(/<svg[\s>][\s\S]*?<\/svg>/g)) {
    const before = html.slice(0, match.index);
    const headings = [...before.matchAll(/<h([1-4])[^>]*>([\s\S]*?)<\/h\1>/g)];
    const last = headings[headings.length - 1];
    const title = last ? textOf(last[2]) : "";
    // A sentence between the heading and the figure says what it shows (study reports have one).
    const between = last ? before.slice(last.index + last[0].length) : "";
    const sentence = /^\s*<p>([\s\S]*?)<\/p>/.exec(between);
    const note = sentence ? textOf(sentence[1]) : "";
    const size = /<svg[^>]*\swidth="([\d.]+)[a-z]*"[^>]*\sheight="([\d.]+)/.exec(match[0]);
    const wide = size ? Number(size[1]) / Number(size[2]) > 2 : false; // side-by-side plots: a whole row
    out.push({ title, note, wide, src: `data:image/svg+xml;charset=utf-8,${encodeURIComponent(match[0])}` });
  }
  return out;
}

export function figureGrid(figures) {
  return h("div", { class: "figures" }, figures.map((f) =>
    h("figure", { class: f.wide ? "figure wide" : "figure" },
      h("img", { src: f.src, alt: f.title || "report figure", loading: "lazy" }),
      f.title ? h("figcaption", {}, h("strong", {}, f.title), f.note ? h("span", { class: "note" }, f.note) : null) : null)));
}
