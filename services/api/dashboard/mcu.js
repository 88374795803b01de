// The multi-cell upset results of an mcu campaign (SPEC §15), read from its report.json
// (densities.<d>.mcu): plain tables of raw values (numbers, {estimate, ci_low, ci_high}
// intervals, strings), which app.js renders with ui.js's cell(). No DOM here, so the
// tables are tested in node against a real campaign's report.

const pct = (share) => `${Number((share * 100).toPrecision(4))} %`;

/** "1: 90 %, 2: 8 %, 3: 2 %" from {"1": 0.9, ...}, sizes ascending. */
export function sharesText(sizes) {
  return Object.entries(sizes || {})
    .sort(([a], [b]) => Number(a) - Number(b))
    .map(([k, v]) => `${k}: ${pct(v)}`)
    .join(", ");
}

/**
 * The tables of an mcu report, or null when no density has an mcu section:
 * { faultModel: {sizes, interleave, text},
 *   comparison: {head, rows}  one row per density: single-bit vs MCU FIT and SIL, DUE FIT,
 *                             SEC-DED without / with interleaving (SDC and DUE FIT), event runs,
 *   bySize: {head, rows}      one row per density × event size: share, event sites, rows with
 *                             C ≠ ∅, measured, P(SDC | k) and its FIT term }
 */
export function mcuTables(report) {
  const densities = Object.entries((report && report.densities) || {}).filter(([, d]) => d && d.mcu);
  if (!densities.length) return null;
  const model = densities[0][1].mcu.fault_model;
  const comparison = {
    head: ["density", "FIT single bit", "FIT MCU", "SIL single", "SIL MCU", "DUE FIT",
      "SEC-DED: SDC FIT", "SEC-DED + interleave: SDC FIT", "SEC-DED + interleave: DUE FIT", "event FI runs", "event sites"],
    rows: densities.map(([label, d]) => {
      const m = d.mcu;
      const without = m.ecc.without_interleaving;
      const withI = m.ecc.with_interleaving;
      return [label, m.single_bit.fit, m.fit, m.single_bit.sil, m.sil, m.due.fit,
        without.sdc_fit, withI.sdc_fit, withI.due_fit, m.fi_runs, m.fi_runs_phase1];
    }),
    interleaved: densities[0][1].mcu.ecc.with_interleaving.interleave,
  };
  const bySize = {
    head: ["density", "size", "share", "event sites", "rows (C ≠ ∅)", "measured", "P(SDC | k)", "FIT term"],
    rows: [],
  };
  for (const [label, d] of densities) {
    const m = d.mcu;
    for (const k of Object.keys(m.fit_by_size).sort((a, b) => Number(a) - Number(b))) {
      const p = m.p_sdc_by_size[k];
      // size 1 is the single bits: measured by the single-bit analysis, named as its source
      bySize.rows.push([label, Number(k), pct(m.fault_model.sizes[k]), p.events, p.rows, p.source || p.measured, p,
        m.fit_by_size[k]]);
    }
  }
  return {
    faultModel: { sizes: model.sizes, interleave: model.interleave, text: `sizes ${sharesText(model.sizes)} · interleave ${model.interleave}` },
    comparison,
    bySize,
  };
}
