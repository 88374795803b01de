// The dashboard: campaign and study lists with live progress (#/), a campaign's page
// (#/campaigns/ID) and a study's page (#/studies/ID). Every datum comes from /v1.

import { ApiError, apiKey, call, download, getJSON, postJSON } from "./api.js";
import { mcuTables } from "./mcu.js";
import {
  ACTIVE, badge, bar, cell, duration, errorTable, figureGrid, figuresOf, h, interval, num, replace, section, timeAgo,
} from "./ui.js";

const view = document.getElementById("view");
const banner = document.getElementById("banner");
const PAGE = 20;
const FAST_POLL_MS = 1500; // while something is queued or running
const SLOW_POLL_MS = 10000; // otherwise: campaigns submitted elsewhere still show up

// A small campaign that finishes in seconds (SPEC §10; fields left out take their defaults).
const DEFAULT_SPEC = {
  robot: "jaco2",
  accelerator: "A2",
  motion_set: { poses: 64, motions: 96, grid: 16, seed: 1 },
  environments: { densities: ["D1", "D2"], count: 20, seed: 2 },
  mode: "cef-aware",
};

const inline = (v) => (Array.isArray(v) ? `[${v.map(inline).join(", ")}]`
  : v && typeof v === "object" ? `{${Object.entries(v).map(([k, x]) => `${JSON.stringify(k)}: ${inline(x)}`).join(", ")}}`
    : JSON.stringify(v));

const LINE = 52; // characters that fit the form's textarea without wrapping

/** A spec as people write it: a field a line, objects inline where they fit. */
function specText(value, indent = "") {
  const inner = `${indent}  `;
  const lines = Object.entries(value).map(([k, v]) => {
    const line = `${inner}${JSON.stringify(k)}: ${inline(v)}`;
    const nested = v && typeof v === "object" && !Array.isArray(v);
    return !nested || line.length <= LINE ? line : `${inner}${JSON.stringify(k)}: ${specText(v, inner)}`;
  });
  return `{\n${lines.join(",\n")}\n${indent}}`;
}

// ---- navigation and polling ----

let generation = 0; // bumped by every navigation: pollers of the previous view stop

/** Run `step` now and again after the delay it returns (ms), until it returns null or the view changes. */
function every(step) {
  const mine = generation;
  const loop = async () => {
    if (mine !== generation) return;
    let next = SLOW_POLL_MS;
    try {
      next = await step();
    } catch (err) {
      if (!(err instanceof ApiError)) console.error(err);
    }
    if (next !== null && mine === generation) setTimeout(loop, document.hidden ? Math.max(next, SLOW_POLL_MS) : next);
  };
  loop();
}

function route() {
  generation += 1;
  refreshList = () => {};
  hideBanner();
  const hash = location.hash.replace(/^#/, "") || "/";
  const campaign = /^\/campaigns\/([^/]+)$/.exec(hash);
  const study = /^\/studies\/([^/]+)$/.exec(hash);
  if (campaign) campaignView(decodeURIComponent(campaign[1]));
  else if (study) studyView(decodeURIComponent(study[1]));
  else listView();
  window.scrollTo(0, 0);
}

// ---- the key ----

const keyInput = document.getElementById("api-key");
const keyState = document.getElementById("key-state");

function showKeyState() {
  const saved = apiKey.get();
  keyInput.value = "";
  keyInput.placeholder = saved ? "key saved in this browser" : "paste a key from cef-api keys create";
  keyState.textContent = saved ? `key …${saved.slice(-4)}` : "no key";
  keyState.className = `key-state ${saved ? "key-saved" : "key-missing"}`;
  document.getElementById("forget-key").hidden = !saved;
}

document.getElementById("key-form").addEventListener("submit", (event) => {
  event.preventDefault();
  if (!keyInput.value.trim()) return;
  apiKey.set(keyInput.value);
  showKeyState();
  route();
});
document.getElementById("forget-key").addEventListener("click", () => {
  apiKey.clear();
  showKeyState();
  route();
});
document.addEventListener("cef:unauthorized", (event) => {
  const [first] = event.detail;
  showBanner(`${first.message}. Enter a key above: "cef-api keys create --name NAME" issues one; `
    + "the embedded default writes one to <CEF_DATA_DIR>/api-key on its first start.");
  keyInput.focus();
});

function showBanner(text) {
  banner.textContent = text;
  banner.hidden = false;
}

function hideBanner() {
  banner.hidden = true;
}

// ---- #/ : lists and the submit form ----

let refreshList = () => {}; // the list view's, to show a submission or a cancel at once

function listView() {
  const studies = section("Studies", { id: "studies", hidden: true }, h("div", { class: "table-wrap" }));
  const campaigns = section("Campaigns", { id: "campaigns" },
    h("p", { class: "muted", id: "campaigns-count" }, "Loading…"),
    h("div", { class: "table-wrap", id: "campaigns-table" }),
    h("div", { class: "pager", id: "campaigns-pager" }));
  replace(view, h("div", { class: "layout" },
    h("div", { class: "col-main" }, studies, campaigns),
    h("aside", { class: "col-side" }, submitForm())));
  let offset = 0;
  const refresh = () => refreshCampaigns(campaigns, offset, (next) => { offset = next; refresh(); });
  refreshList = () => { refresh().catch(() => {}); refreshStudies(studies); }; // failures show in the card
  every(refresh);
  every(() => refreshStudies(studies));
}

async function refreshCampaigns(card, offset, goTo) {
  let page;
  try {
    page = await getJSON(`/v1/campaigns?limit=${PAGE}&offset=${offset}`);
  } catch (err) {
    replace(card.querySelector("#campaigns-count"), err.message);
    delete card.dataset.page; // redraw on the next answer
    throw err;
  }
  const shown = page.items.length;
  const fresh = JSON.stringify(page);
  if (card.dataset.page === fresh && !page.items.some((c) => ACTIVE.has(c.status))) return SLOW_POLL_MS; // nothing moved
  card.dataset.page = fresh;
  replace(card.querySelector("#campaigns-count"), page.total
    ? `${page.total} campaign${page.total === 1 ? "" : "s"}` + (page.total > shown ? `, ${offset + 1}–${offset + shown} shown` : "")
    : "No campaigns yet: submit one with the form.");
  const rows = page.items.map(campaignRow);
  replace(card.querySelector("#campaigns-table"), shown ? h("table", { class: "list" },
    h("thead", {}, h("tr", {}, ["campaign", "robot / accelerator", "densities", "status", "progress", "submitted", "took", ""]
      .map((t) => h("th", {}, t)))),
    h("tbody", {}, rows)) : null);
  replace(card.querySelector("#campaigns-pager"),
    offset > 0 ? h("button", { type: "button", class: "quiet", onclick: () => goTo(Math.max(0, offset - PAGE)) }, "← newer") : null,
    offset + shown < page.total ? h("button", { type: "button", class: "quiet", onclick: () => goTo(offset + PAGE) }, "older →") : null);
  return page.items.some((c) => ACTIVE.has(c.status)) ? FAST_POLL_MS : SLOW_POLL_MS;
}

function campaignTitle(spec) {
  return `${spec.robot} / ${spec.accelerator}`;
}

function phaseCaption(c) {
  if (c.status === "succeeded") return "done";
  if (c.status === "failed") return "failed";
  if (c.status === "cancelled") return "cancelled";
  return `${c.phase} · ${Math.round(c.progress.fraction * 100)} %`;
}

function cancelButton(path, onDone) {
  const button = h("button", { type: "button", class: "danger small cancel" }, "Cancel");
  button.addEventListener("click", async () => {
    button.disabled = true;
    try {
      await postJSON(path);
    } catch (err) {
      showBanner(`Cancel refused: ${err.message}`);
    }
    onDone();
  });
  return button;
}

function campaignRow(c) {
  const envs = c.spec.environments || {};
  return h("tr", { dataset: { id: c.id, status: c.status } },
    h("td", {}, h("a", { href: `#/campaigns/${c.id}`, class: "id-link" }, c.id.slice(0, 8))),
    h("td", {}, h("strong", {}, campaignTitle(c.spec)), h("div", { class: "muted small" }, c.spec.mode)),
    h("td", {}, (envs.densities || []).join(" "), h("div", { class: "muted small" }, `${num(envs.count)} environments`)),
    h("td", { class: "status" }, badge(c.status)),
    h("td", { class: "progress-cell" }, bar(c.progress.fraction, phaseCaption(c), c.status)),
    h("td", { title: c.created_at }, timeAgo(c.created_at)),
    h("td", {}, c.started_at ? duration(c.started_at, c.finished_at) : "–"),
    h("td", {}, ACTIVE.has(c.status) ? cancelButton(`/v1/campaigns/${c.id}/cancel`, () => refreshList()) : null));
}

function itemsOf(answer) {
  return Array.isArray(answer) ? answer : answer.items || answer.studies || [];
}

function studyFraction(s) {
  const p = s.progress;
  if (typeof p === "number") return p;
  if (p && typeof p.fraction === "number") return p.fraction;
  if (p && typeof p.done === "number" && p.total) return p.done / p.total;
  return s.status === "succeeded" ? 1 : 0;
}

function studyCount(s) {
  if (s.progress && typeof s.progress.campaigns === "number") return s.progress.campaigns;
  return Array.isArray(s.campaigns) ? s.campaigns.length : null;
}

/** "3 succeeded · 1 running" from a study's progress counts. */
function studyCounts(s) {
  const p = s.progress || {};
  return ["succeeded", "running", "queued", "failed", "cancelled"].filter((k) => p[k]).map((k) => `${p[k]} ${k}`).join(" · ");
}

async function refreshStudies(card) {
  let answer;
  try {
    answer = await getJSON("/v1/studies?limit=50");
  } catch (err) {
    card.hidden = true;
    return err.status === 404 || err.status === 405 ? null : SLOW_POLL_MS; // no studies API here: stop asking
  }
  const studies = itemsOf(answer);
  card.hidden = false;
  const kinds = document.getElementById("kind-switch");
  if (kinds) kinds.hidden = false;
  replace(card.querySelector(".table-wrap"), studies.length ? h("table", { class: "list", id: "studies-table" },
    h("thead", {}, h("tr", {}, ["study", "name", "campaigns", "status", "progress", "submitted"].map((t) => h("th", {}, t)))),
    h("tbody", {}, studies.map((s) => h("tr", { dataset: { id: s.id, status: s.status } },
      h("td", {}, h("a", { href: `#/studies/${s.id}`, class: "id-link" }, String(s.id).slice(0, 8))),
      h("td", {}, h("strong", {}, s.name || (s.study && s.study.name) || "–")),
      h("td", {}, num(studyCount(s))),
      h("td", { class: "status" }, badge(s.status)),
      h("td", { class: "progress-cell" }, bar(studyFraction(s), studyCounts(s) || null, s.status)),
      h("td", { title: s.created_at }, timeAgo(s.created_at))))))
    : h("p", { class: "muted" }, "No studies yet (cef study submit STUDY.json)."));
  return studies.some((s) => ACTIVE.has(s.status)) ? FAST_POLL_MS : SLOW_POLL_MS;
}

// What the form submits: a campaign always, a study once the API has studies.
const KINDS = {
  campaign: {
    path: "/v1/campaigns", view: "campaigns", title: "New campaign", button: "Submit campaign",
    help: "A campaign spec (SPEC §10) as JSON; fields left out take their defaults.",
    example: () => DEFAULT_SPEC,
  },
  study: {
    path: "/v1/studies", view: "studies", title: "New study", button: "Submit study",
    help: "A study (SPEC §14): a base spec and axes (dotted spec fields → values); one campaign per combination.",
    example: () => {
      const { mode, ...base } = DEFAULT_SPEC;
      return { name: "modes", base, axes: { mode: [mode, "uniform"] } };
    },
  },
};

function submitForm() {
  let kind = KINDS.campaign;
  const title = h("h2", {}, kind.title);
  const help = h("p", { class: "muted small" }, kind.help);
  const text = h("textarea", { id: "spec", rows: 20, spellcheck: "false", "aria-label": "spec (JSON)" });
  text.value = specText(kind.example());
  const result = h("div", { id: "submit-result" });
  const submit = h("button", { type: "submit", id: "submit" }, kind.button);
  const allFields = h("button", { type: "button", class: "quiet", onclick: () => fillDefaults(text, result) }, "All fields");
  const choose = (name) => {
    kind = KINDS[name];
    for (const b of switcher.querySelectorAll("button")) b.classList.toggle("active", b.dataset.kind === name);
    title.textContent = kind.title;
    help.textContent = kind.help;
    submit.textContent = kind.button;
    allFields.hidden = name !== "campaign";
    text.value = specText(kind.example());
    replace(result);
  };
  const switcher = h("div", { class: "switch", id: "kind-switch", hidden: true },
    Object.keys(KINDS).map((name) => h("button", { type: "button", class: name === "campaign" ? "active" : "", dataset: { kind: name },
      onclick: () => choose(name) }, name)));
  const form = h("form", { id: "submit-form" }, help, text,
    h("div", { class: "buttons" }, submit,
      h("button", { type: "button", class: "quiet", id: "example", onclick: () => { text.value = specText(kind.example()); } }, "Example"),
      allFields),
    result);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      JSON.parse(text.value);
    } catch (err) {
      replace(result, errorTable([{ field: "body", message: `is not valid JSON (${err.message})`, allowed: "a JSON object" }]));
      return;
    }
    submit.disabled = true;
    replace(result, h("p", { class: "muted" }, "Submitting…"));
    try {
      const made = await postJSON(kind.path, text.value);
      replace(result, h("p", { class: "ok" }, "Queued ",
        h("a", { href: `#/${kind.view}/${made.id}`, id: "submitted-link" }, made.id.slice(0, 8)), "."));
      refreshList();
    } catch (err) {
      replace(result, err instanceof ApiError ? errorTable(err.detail, err.status) : String(err));
    } finally {
      submit.disabled = false;
    }
  });
  return h("section", { class: "card", id: "new-campaign" }, h("div", { class: "card-head" }, title, switcher), form);
}

async function fillDefaults(text, result) {
  try {
    const catalog = await getJSON("/v1/catalog");
    text.value = specText({ ...catalog.defaults, ...DEFAULT_SPEC });
  } catch (err) {
    replace(result, errorTable(err.detail, err.status));
  }
}

// ---- #/campaigns/ID ----

function campaignView(id) {
  const header = h("section", { class: "card", id: "campaign-header" }, h("p", { class: "muted" }, "Loading…"));
  const body = h("div", { id: "campaign-body" });
  replace(view, h("p", {}, h("a", { href: "#/" }, "← all campaigns")), header, body);
  let reportShown = false;
  every(async () => {
    let c;
    try {
      c = await getJSON(`/v1/campaigns/${encodeURIComponent(id)}`);
    } catch (err) {
      replace(header, errorTable(err.detail, err.status));
      return err.status === 404 ? null : SLOW_POLL_MS;
    }
    renderCampaignHeader(header, c);
    if (c.status === "succeeded" && !reportShown) {
      reportShown = true;
      renderReport(body, c);
    }
    return ACTIVE.has(c.status) ? FAST_POLL_MS : null;
  });
}

function renderCampaignHeader(card, c) {
  const p = c.progress;
  const phases = [
    ["prepare", p.prepare], ["phase 1", p.phase1], ["phase 2", p.phase2], ["report", p.report],
  ].map(([name, s]) => h("li", { class: s.total && s.done >= s.total ? "phase-done" : "" },
    h("span", { class: "phase-name" }, name), ` ${s.done}/${s.total}`, s.reused ? h("span", { class: "muted" }, " (reused)") : null));
  replace(card,
    h("div", { class: "title-row" },
      h("h1", {}, campaignTitle(c.spec), h("span", { class: "muted" }, ` · ${c.spec.mode}`)),
      badge(c.status),
      ACTIVE.has(c.status) ? cancelButton(`/v1/campaigns/${c.id}/cancel`, () => route()) : null),
    h("dl", { class: "meta" },
      h("dt", {}, "id"), h("dd", {}, h("code", {}, c.id)),
      h("dt", {}, "submitted"), h("dd", { title: c.created_at }, new Date(c.created_at).toLocaleString()),
      h("dt", {}, "took"), h("dd", {}, c.started_at ? duration(c.started_at, c.finished_at) : "–"),
      h("dt", {}, "environments"), h("dd", {}, `${(c.spec.environments.densities || []).join(", ")} · ${num(c.spec.environments.count)} each`),
      h("dt", {}, "motion set"), h("dd", {}, `${num(c.spec.motion_set.poses)} poses, ${num(c.spec.motion_set.motions)} motions, grid ${c.spec.motion_set.grid}`),
      c.checksum ? [h("dt", {}, "checksum"), h("dd", {}, h("code", { title: c.checksum }, c.checksum.slice(0, 16) + "…"))] : null),
    bar(p.fraction, phaseCaption(c), c.status),
    h("ul", { class: "phases" }, phases),
    c.error ? h("div", { class: "errors", role: "alert" }, h("p", {}, c.error)) : null);
}

async function renderReport(body, c) {
  const base = `/v1/campaigns/${c.id}`;
  const summary = section("Summary per density", { id: "summary" }, h("p", { class: "muted" }, "Loading…"));
  const figures = section("Figures", { id: "figures" }, h("p", { class: "muted" }, "Loading…"));
  const placement = section("Placement (protected memory)", { id: "placement" });
  const plans = section("Mitigation plans", { id: "plans" });
  const files = section("Bundle files", { id: "files" }, fileList((name) => `${base}/files/${encodeURIComponent(name)}`, c.files));
  const spec = section("Spec", { id: "spec-card" },
    h("details", {}, h("summary", {}, "the full spec, defaults filled in"), h("pre", {}, JSON.stringify(c.spec, null, 2))));
  const isMcu = c.spec.fault_model && c.spec.fault_model.kind === "mcu";
  const mcu = isMcu ? section("Multi-cell upsets", { id: "mcu" }, h("p", { class: "muted" }, "Loading…")) : null;
  replace(body, h("div", { class: "layout" },
    h("div", { class: "col-main" }, summary, mcu, figures, plans),
    h("aside", { class: "col-side" }, placement, files, spec)));

  const show = (card, promise) => promise.catch((err) =>
    replace(card, card.firstChild, err instanceof ApiError ? errorTable(err.detail, err.status) : String(err)));
  show(summary, Promise.all([getJSON(`${base}/sdc`), getJSON(`${base}/fit`), getJSON(`${base}/sil`)]).then(([sdc, fit, sil]) =>
    replace(summary, summary.firstChild,
      h("p", { class: "muted small" }, `bits in the CDM: ${num(fit.bits_cdm)} · intervals at ${num(c.spec.confidence * 100)} % confidence · SIL judged on the interval's upper end`),
      h("table", { class: "report", id: "summary-table" },
        h("thead", {}, h("tr", {}, ["density", "P(SDC-C) [CI]", "FIT [CI]", "SIL", "FI runs"].map((t) => h("th", {}, t)))),
        h("tbody", {}, Object.keys(fit.densities).map((label) => h("tr", { dataset: { density: label } },
          h("th", {}, label),
          h("td", { class: "p-sdc" }, interval(sdc.densities[label].p_sdc)),
          h("td", { class: "fit" }, interval(fit.densities[label])),
          h("td", { class: "sil-cell" }, h("span", { class: `sil sil-${sil.densities[label]}` }, `SIL ${sil.densities[label]}`)),
          h("td", {}, num(sdc.densities[label].fi_runs)))))))));
  if (isMcu) {
    show(mcu, getJSON(`${base}/files/report.json`).then((report) => replace(mcu, mcu.firstChild, mcuSection(mcuTables(report)))));
  }
  show(figures, call(`${base}/report.html`).then((r) => r.text()).then((html) =>
    replace(figures, figures.firstChild, figureGrid(figuresOf(html)))));
  show(plans, getJSON(`${base}/mitigation`).then((m) => {
    replace(plans, plans.firstChild, plansTable(m));
    replace(placement, placement.firstChild, placementForm(base, m));
  }));
}

/** The SPEC §15 section of an mcu campaign (mcu.js's tables; the headline summary above
 * holds the MCU figures already, this one puts them beside the single-bit ones). */
function mcuSection(tables) {
  if (!tables) return h("p", { class: "muted" }, "The report has no multi-cell upset section.");
  const table = (id, t) => h("div", { class: "table-wrap" }, h("table", { class: "report", id },
    h("thead", {}, h("tr", {}, t.head.map((name) => h("th", {}, name)))),
    h("tbody", {}, t.rows.map((row) => h("tr", { dataset: { density: row[0] } },
      h("th", {}, row[0]), row.slice(1).map((v) => h("td", {}, cell(v))))))));
  return [
    h("p", { class: "muted small", id: "mcu-fault-model" }, `Fault model: multi-cell upsets, ${tables.faultModel.text}. `
      + "FIT single bit vs MCU (SPEC §15: Σ_k share_k · P(SDC | k)), DUE FIT of SEC-DED on every word at this interleave, "
      + `and SEC-DED with the rows interleaved to ${tables.comparison.interleaved} (every event corrected).`),
    table("mcu-comparison", tables.comparison),
    h("h3", {}, "FIT by event size"),
    table("mcu-by-size", tables.bySize),
  ];
}

function plansTable(mitigation) {
  const rows = [];
  for (const [label, d] of Object.entries(mitigation.densities)) {
    for (const p of d.plans || []) {
      rows.push(h("tr", {},
        h("th", {}, label), h("td", {}, `SIL ${p.sil_target}`), h("td", {}, p.feasible ? "yes" : "no"),
        h("td", {}, num(p.fit_after)), h("td", {}, num(p.area_overhead_percent)), h("td", {}, num(p.power_overhead_percent)),
        h("td", { class: "left" }, Object.entries(p.structures || {}).map(([k, v]) => `${k}: ${num(v)}`).join(", "))));
    }
  }
  return h("table", { class: "report" },
    h("thead", {}, h("tr", {}, ["density", "target", "feasible", "FIT after", "area %", "power %"].map((t) => h("th", {}, t)),
      h("th", { class: "left" }, "structures"))),
    h("tbody", {}, rows));
}

function placementForm(base, mitigation) {
  const labels = Object.keys(mitigation.densities);
  const density = h("select", { id: "placement-density" }, labels.map((l) => h("option", { value: l }, l)));
  const heuristic = h("select", { id: "placement-heuristic" });
  const fillHeuristics = () => {
    const names = Object.keys(mitigation.densities[density.value].curves || {});
    replace(heuristic, names.map((n) => h("option", { value: n, selected: n === "cef" }, n)));
  };
  density.addEventListener("change", fillHeuristics);
  fillHeuristics();
  const budget = h("input", { id: "placement-budget", type: "text", value: "0.1", inputmode: "decimal", size: 8 });
  const result = h("div", { id: "placement-result" });
  const button = h("button", { type: "submit", id: "placement-download" }, "Download CSV");
  const form = h("form", { class: "placement-form" },
    h("p", { class: "muted small" }, "Which (motion, address) structures go into protected memory for a budget: "
      + "a fraction of the bits (≤ 1) or a number of bits."),
    h("div", { class: "fields" },
      h("label", {}, "density", density), h("label", {}, "heuristic", heuristic), h("label", {}, "budget", budget)),
    h("div", { class: "buttons" }, button),
    result);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    button.disabled = true;
    const query = new URLSearchParams({ budget: budget.value.trim(), heuristic: heuristic.value, density: density.value, format: "csv" });
    try {
      const { name, blob, response } = await download(`${base}/placement?${query}`, "placement.csv");
      const lines = (await blob.text()).trim().split("\n");
      replace(result, h("p", { class: "ok", id: "placement-summary" },
        `Saved ${name}: ${num(lines.length - 1)} structures, ${num(Number(response.headers.get("X-Protected-Bits")))} protected bits, `
        + `FIT left ${num(Number(response.headers.get("X-Fit-Left")))}.`),
      h("table", { class: "report small" },
        h("thead", {}, h("tr", {}, lines[0].split(",").map((t) => h("th", {}, t)))),
        h("tbody", {}, lines.slice(1, 6).map((line) => h("tr", {}, line.split(",").map((v) => h("td", {}, num(Number(v)))))))),
      lines.length > 6 ? h("p", { class: "muted small" }, `… ${num(lines.length - 6)} more rows in the file`) : null);
    } catch (err) {
      replace(result, err instanceof ApiError ? errorTable(err.detail, err.status) : String(err));
    } finally {
      button.disabled = false;
    }
  });
  return form;
}

function fileList(urlOf, names) {
  if (!names || !names.length) return h("p", { class: "muted" }, "No files.");
  return h("ul", { class: "files", id: "file-list" }, names.map((name) => {
    const button = h("button", { type: "button", class: "quiet small" }, "download");
    button.addEventListener("click", async () => {
      button.disabled = true;
      try {
        await download(urlOf(name), name);
      } catch (err) {
        showBanner(`Download refused: ${err.message}`);
      } finally {
        button.disabled = false;
      }
    });
    return h("li", { dataset: { name } }, h("code", {}, name), button);
  }));
}

// ---- #/studies/ID ----

function studyCampaigns(s) {
  return (Array.isArray(s.campaigns) ? s.campaigns : []).map((c) => ({
    id: c.campaign_id || c.id, axes: c.axis_values || c.axes || {}, status: c.status, reused: c.reused,
  }));
}

function studyView(id) {
  const base = `/v1/studies/${encodeURIComponent(id)}`;
  const header = h("section", { class: "card", id: "study-header" }, h("p", { class: "muted" }, "Loading…"));
  const body = h("div", { id: "study-body" });
  replace(view, h("p", {}, h("a", { href: "#/" }, "← all campaigns and studies")), header, body);
  let reportShown = false;
  every(async () => {
    let s;
    try {
      s = await getJSON(base);
    } catch (err) {
      replace(header, errorTable(err.detail, err.status));
      return err.status === 404 ? null : SLOW_POLL_MS;
    }
    renderStudyHeader(header, base, s);
    if (s.status === "succeeded" && !reportShown) {
      reportShown = true;
      renderStudyReport(body, base, s);
    }
    return ACTIVE.has(s.status) ? FAST_POLL_MS : null;
  });
}

function renderStudyHeader(card, base, s) {
  const members = studyCampaigns(s);
  const axes = (s.spec && s.spec.axes) || {};
  const axisNames = members.length ? Object.keys(members[0].axes) : Object.keys(axes);
  replace(card,
    h("div", { class: "title-row" },
      h("h1", {}, `Study ${s.name || String(s.id).slice(0, 8)}`),
      badge(s.status),
      ACTIVE.has(s.status) ? cancelButton(`${base}/cancel`, () => route()) : null),
    h("dl", { class: "meta" },
      h("dt", {}, "id"), h("dd", {}, h("code", {}, s.id)),
      h("dt", {}, "submitted"), h("dd", { title: s.created_at }, new Date(s.created_at).toLocaleString()),
      h("dt", {}, "axes"), h("dd", {}, Object.entries(axes).map(([k, v]) => `${k} (${Array.isArray(v) ? v.length : 1})`).join(" × ") || "–"),
      h("dt", {}, "took"), h("dd", {}, s.finished_at ? duration(s.created_at, s.finished_at) : "–")),
    bar(studyFraction(s), studyCounts(s) || null, s.status),
    s.files && s.files.length ? h("div", { class: "inline-files", id: "study-files" }, h("span", { class: "muted small" }, "report files"),
      fileList((name) => `${base}/${name}`, s.files)) : null,
    s.error ? h("div", { class: "errors", role: "alert" }, h("p", {}, s.error)) : null,
    members.length ? h("table", { class: "list", id: "study-campaigns" },
      h("thead", {}, h("tr", {}, h("th", {}, "campaign"), axisNames.map((a) => h("th", {}, a)), h("th", {}, "status"))),
      h("tbody", {}, members.map((m) => h("tr", { dataset: { id: m.id, status: m.status } },
        h("td", {}, h("a", { href: `#/campaigns/${m.id}`, class: "id-link" }, String(m.id).slice(0, 8)),
          m.reused ? h("span", { class: "muted small" }, " reused") : null),
        axisNames.map((a) => h("td", {}, cell(m.axes[a]))),
        h("td", {}, m.status ? badge(m.status) : "–"))))) : null);
}

const COMPARISON = [
  ["density", (r) => r.density],
  ["P(SDC-C) [CI]", (r) => interval(r.p_sdc)],
  ["FIT [CI]", (r) => interval(r.fit)],
  ["SIL", (r) => h("span", { class: `sil sil-${r.sil}` }, `SIL ${r.sil}`)],
  ["FI runs", (r) => num(r.fi_runs)],
  ["Phase 1 runs", (r) => num(r.fi_runs_phase1)],
  ["speedup", (r) => (r.speedup == null ? "–" : `${num(r.speedup, 3)}×`)],
  ["error vs exhaustive", (r) => {
    const e = r.error_vs_exhaustive;
    return e && e.rel_error != null ? `${num(100 * e.rel_error, 3)} %` : "–";
  }],
];

const axesKey = (values) => JSON.stringify(Object.entries(values || {}).sort(([a], [b]) => (a < b ? -1 : 1)));

/** The comparison, a row per campaign × density. Rows name campaigns by content id (the
 * same report.json in process and here); the link goes to the service campaign with the
 * row's axis values. */
function comparisonTable(rows, members) {
  const campaignOf = new Map(members.map((m) => [axesKey(m.axes), m.id]));
  const axes = [];
  for (const r of rows) for (const a of Object.keys(r.axes || {})) if (!axes.includes(a)) axes.push(a);
  return h("table", { class: "report", id: "comparison-table" },
    h("thead", {}, h("tr", {}, h("th", {}, "campaign"), axes.map((a) => h("th", { class: "left" }, a)),
      COMPARISON.map(([title]) => h("th", {}, title)))),
    h("tbody", {}, rows.map((r) => {
      const id = campaignOf.get(axesKey(r.axes));
      return h("tr", { dataset: { campaign: id || "", density: r.density } },
      h("td", { class: "left" }, id ? h("a", { href: `#/campaigns/${id}`, class: "id-link" }, id.slice(0, 8)) : "–"),
      axes.map((a) => h("td", { class: "left" }, cell((r.axes || {})[a]))),
      COMPARISON.map(([, value]) => h("td", {}, value(r))));
    })));
}

function paperTable(rows) {
  return h("table", { class: "report", id: "paper-table" },
    h("thead", {}, h("tr", {}, h("th", {}, "claim"), h("th", {}, "paper"), h("th", {}, "measured"),
      h("th", { class: "left" }, "how measured"), h("th", { class: "left" }, "reading"))),
    h("tbody", {}, rows.map((r) => h("tr", {},
      h("td", { class: "left" }, r.claim), h("td", {}, cell(r.paper)), h("td", {}, cell(r.measured)),
      h("td", { class: "left small" }, r.how || ""), h("td", { class: "left small" }, r.reading || "")))));
}

function renderStudyReport(body, base, s) {
  const table = section("Comparison", { id: "comparison" }, h("p", { class: "muted" }, "Loading…"));
  const paper = section("The paper's figures beside ours", { id: "paper", hidden: true });
  const figures = section("Figures", { id: "study-figures" }, h("p", { class: "muted" }, "Loading…"));
  replace(body, h("div", { class: "stack" }, table, figures, paper));
  const fail = (card) => (err) => replace(card, card.firstChild, err instanceof ApiError ? errorTable(err.detail, err.status) : String(err));
  getJSON(`${base}/report.json`).then((report) => {
    const rows = report.table || [];
    replace(table, table.firstChild,
      h("p", { class: "muted small" }, `${num(rows.length)} rows: one per campaign × density; intervals as in each campaign's report`),
      h("div", { class: "table-wrap" }, comparisonTable(rows, studyCampaigns(s))));
    if (Array.isArray(report.paper) && report.paper.length) {
      paper.hidden = false;
      replace(paper, paper.firstChild, h("div", { class: "table-wrap" }, paperTable(report.paper)));
    }
  }).catch(fail(table));
  call(`${base}/report.html`).then((r) => r.text())
    .then((html) => replace(figures, figures.firstChild, figureGrid(figuresOf(html)))).catch(fail(figures));
}

// ---- start ----

showKeyState();
window.addEventListener("hashchange", route);
route();
