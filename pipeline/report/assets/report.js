// REPORT.html's charts, drawn from the JSON in #chart-data (written by pipeline/report/src/html.rs).
// Plain DOM and SVG, no library, nothing fetched. `#selftest` in the URL makes the page check its
// own hover and toggles after drawing and write what it saw into #selftest-result.
(() => {
  'use strict';
  const errors = [];
  const recordErrors = () => {
    document.body.dataset.errors = String(errors.length);
    document.body.dataset.errorText = errors.join(' | ');
  };
  window.addEventListener('error', (e) => {
    errors.push(String(e.message));
    recordErrors();
  });
  const consoleError = console.error.bind(console);
  console.error = (...args) => {
    errors.push(args.join(' '));
    recordErrors();
    consoleError(...args);
  };

  const SVG_NS = 'http://www.w3.org/2000/svg';
  const tooltip = document.getElementById('tooltip');
  // What is shown: conditions switched off, and whether the per-run curves are on.
  const state = { hidden: new Set(), runs: false };
  const charts = [];
  const controlBars = [];

  function svgEl(name, attrs, parent) {
    const e = document.createElementNS(SVG_NS, name);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
    if (parent) parent.appendChild(e);
    return e;
  }

  function htmlEl(name, attrs, parent, text) {
    const e = document.createElement(name);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, String(v));
    if (text !== undefined) e.textContent = text;
    if (parent) parent.appendChild(e);
    return e;
  }

  const finite = (v) => typeof v === 'number' && Number.isFinite(v);
  const fmtNum = (v) => (finite(v) ? String(Number(v.toPrecision(4))) : '–');
  const fmtSteps = (v) => (Math.abs(v) >= 1000 ? `${Number((v / 1000).toPrecision(4))}k` : String(v));

  function ticks(lo, hi, n) {
    const span = hi - lo;
    const mag = Math.pow(10, Math.floor(Math.log10(span / n)));
    const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => span / s <= n) || 10 * mag;
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Number(v.toPrecision(12)));
    return out;
  }

  // [[x0, x1], [y0, y1]] over the points and bands of `series`, padded a little in y.
  function extent(series) {
    let x0 = Infinity;
    let x1 = -Infinity;
    let y0 = Infinity;
    let y1 = -Infinity;
    for (const s of series) {
      for (const [x, y] of s.points) {
        x0 = Math.min(x0, x);
        x1 = Math.max(x1, x);
        y0 = Math.min(y0, y);
        y1 = Math.max(y1, y);
      }
      for (const [, lo, hi] of s.band) {
        y0 = Math.min(y0, lo);
        y1 = Math.max(y1, hi);
      }
    }
    if (!finite(x0)) return [[0, 1], [0, 1]];
    if (!(x1 > x0)) [x0, x1] = [x0 - 1, x1 + 1];
    if (!(y1 > y0)) [y0, y1] = [y0 - 1, y1 + 1];
    const pad = (y1 - y0) * 0.05;
    return [[x0, x1], [y0 - pad, y1 + pad]];
  }

  function showTip(text, x, y) {
    tooltip.textContent = text;
    tooltip.hidden = false;
    tooltip.style.left = `${x + 14}px`;
    tooltip.style.top = `${y + 14}px`;
  }

  function hideTip() {
    tooltip.hidden = true;
  }

  const visible = (s) => !state.hidden.has(s.group) && (s.kind === 'mean' || state.runs);

  // What every chart has: y grid lines with their values, the plot frame, the title and the
  // rotated y-axis label. `box` is the view box's size and margins, `sy` maps a y value into it.
  function axes(svg, box, sy, yd, title, yLabel) {
    const { W, H, m } = box;
    for (const t of ticks(yd[0], yd[1], 5)) {
      svgEl('line', { class: 'grid', x1: m.l, x2: W - m.r, y1: sy(t), y2: sy(t) }, svg);
      svgEl('text', { class: 'axis', x: m.l - 6, y: sy(t) + 4, 'text-anchor': 'end' }, svg).textContent = fmtNum(t);
    }
    svgEl('rect', { class: 'frame', x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b }, svg);
    svgEl('text', { class: 'title', x: m.l, y: 18 }, svg).textContent = title;
    const label = svgEl('text', { class: 'axis', 'text-anchor': 'middle' }, svg);
    label.setAttribute('transform', `translate(14 ${(m.t + H - m.b) / 2}) rotate(-90)`);
    label.textContent = yLabel;
  }

  // The view-box coordinates of a screen position over `svg`.
  function toView(svg, box, clientX, clientY) {
    const r = svg.getBoundingClientRect();
    return [((clientX - r.left) * box.W) / r.width, ((clientY - r.top) * box.H) / r.height];
  }

  // A real mousemove at view-box coordinates (vx, vy) of `svg`; the tooltip's text after it, or
  // null when none showed.
  function moveAt(svg, box, vx, vy) {
    const r = svg.getBoundingClientRect();
    const clientX = r.left + (vx * r.width) / box.W;
    const clientY = r.top + (vy * r.height) / box.H;
    svg.dispatchEvent(new MouseEvent('mousemove', { clientX, clientY, bubbles: true }));
    return tooltip.hidden ? null : tooltip.textContent;
  }

  // A line chart that redraws itself from `state`. Each series: { group (the condition), kind
  // ('mean' or 'run'), color, points [[x, y]], band [[x, low, high]], tip(point) -> text }.
  // `domain()` gives the axes at draw time, so a chart can share its y-axis with others.
  function lineChart(parent, opts) {
    const W = opts.width;
    const H = opts.height;
    const m = { l: 60, r: 14, t: 28, b: 42 };
    const box = { W, H, m };
    const svg = svgEl('svg', { viewBox: `0 0 ${W} ${H}`, role: 'img', 'aria-label': opts.title }, parent);
    const series = opts.series.map((s) => ({
      ...s,
      points: s.points.filter(([x, y]) => finite(x) && finite(y)),
      band: s.band.filter(([x, lo, hi]) => finite(x) && finite(lo) && finite(hi)),
    }));
    let sx = (x) => x;
    let sy = (y) => y;
    const marker = svgEl('circle', { r: 4.5, fill: 'none', stroke: '#000', 'stroke-width': 1.5 }, null);

    function draw() {
      svg.replaceChildren();
      const [xd, yd] = opts.domain(series.filter(visible));
      sx = (x) => m.l + ((x - xd[0]) / (xd[1] - xd[0])) * (W - m.l - m.r);
      sy = (y) => H - m.b - ((y - yd[0]) / (yd[1] - yd[0])) * (H - m.t - m.b);
      axes(svg, box, sy, yd, opts.title, opts.yLabel);
      for (const t of ticks(xd[0], xd[1], 6)) {
        svgEl('line', { class: 'grid', x1: sx(t), x2: sx(t), y1: m.t, y2: H - m.b }, svg);
        svgEl('text', { class: 'axis', x: sx(t), y: H - m.b + 15, 'text-anchor': 'middle' }, svg).textContent =
          fmtSteps(t);
      }
      svgEl('text', { class: 'axis', x: (m.l + W - m.r) / 2, y: H - 8, 'text-anchor': 'middle' }, svg).textContent =
        opts.xLabel;
      for (const s of series.filter(visible)) {
        const g = svgEl('g', { 'data-group': s.group, 'data-kind': s.kind }, svg);
        if (s.band.length > 1) {
          const upper = s.band.map(([x, , hi]) => `${sx(x)},${sy(hi)}`);
          const lower = s.band.map(([x, lo]) => `${sx(x)},${sy(lo)}`).reverse();
          svgEl('polygon', { points: upper.concat(lower).join(' '), fill: s.color, 'fill-opacity': 0.18 }, g);
        }
        const width = s.kind === 'mean' ? 2.2 : 1;
        const line = s.points.map(([x, y]) => `${sx(x)},${sy(y)}`).join(' ');
        const opacity = s.kind === 'mean' ? 1 : 0.5;
        svgEl('polyline', { points: line, fill: 'none', stroke: s.color, 'stroke-width': width, 'stroke-opacity': opacity }, g);
      }
      hideTip();
    }

    // The visible point nearest to (vx, vy) in view coordinates, within 30 units.
    function nearest(vx, vy) {
      let best = null;
      let bestDistance = 30 * 30;
      for (const s of series.filter(visible)) {
        for (const p of s.points) {
          const d = (sx(p[0]) - vx) ** 2 + (sy(p[1]) - vy) ** 2;
          if (d < bestDistance) [best, bestDistance] = [{ s, p }, d];
        }
      }
      return best;
    }

    function hover(clientX, clientY, pageX, pageY) {
      const [vx, vy] = toView(svg, box, clientX, clientY);
      const hit = nearest(vx, vy);
      if (!hit) {
        marker.remove();
        hideTip();
        return;
      }
      marker.setAttribute('cx', sx(hit.p[0]));
      marker.setAttribute('cy', sy(hit.p[1]));
      svg.appendChild(marker);
      showTip(hit.s.tip(hit.p), pageX, pageY);
    }

    svg.addEventListener('mousemove', (ev) => hover(ev.clientX, ev.clientY, ev.pageX, ev.pageY));
    svg.addEventListener('mouseleave', () => {
      marker.remove();
      hideTip();
    });

    draw();
    return {
      id: opts.id,
      redraw: draw,
      // How many series are drawn now.
      visibleCount: () => series.filter(visible).length,
      // Hovers the middle point of the last visible series of `kind` (drawn on top) and returns
      // the tooltip's text, or null when nothing showed.
      probe: (kind) => {
        const s = series.filter(visible).findLast((x) => x.kind === kind && x.points.length > 0);
        if (!s) return null;
        const p = s.points[Math.floor(s.points.length / 2)];
        return moveAt(svg, box, sx(p[0]), sy(p[1]));
      },
    };
  }

  function redrawAll() {
    for (const c of charts) c.redraw();
    for (const refresh of controlBars) refresh();
  }

  // Check boxes for each condition and for the per-run curves; they act on every chart.
  // `labelled`: show each condition's legend entry (with n) rather than its name.
  function controlBar(parent, conditions, labelled) {
    const bar = htmlEl('div', { class: 'controls' }, parent);
    const boxes = conditions.map((c) => {
      const label = htmlEl('label', {}, bar);
      const box = htmlEl('input', { type: 'checkbox', 'data-condition': c.name }, label);
      box.checked = true;
      htmlEl('span', { class: 'swatch', style: `background:${c.color}` }, label);
      label.appendChild(document.createTextNode(labelled ? c.label : c.name));
      box.addEventListener('change', () => {
        if (box.checked) state.hidden.delete(c.name);
        else state.hidden.add(c.name);
        redrawAll();
      });
      return [box, c.name];
    });
    const label = htmlEl('label', {}, bar);
    const runs = htmlEl('input', { type: 'checkbox', 'data-runs': '' }, label);
    label.appendChild(document.createTextNode('per-run curves'));
    runs.addEventListener('change', () => {
      state.runs = runs.checked;
      redrawAll();
    });
    controlBars.push(() => {
      for (const [box, name] of boxes) box.checked = !state.hidden.has(name);
      runs.checked = state.runs;
    });
  }

  function bandAt(c, t) {
    const b = c.band.find((x) => x[0] === t);
    return b ? `\nband ${fmtNum(b[1])} to ${fmtNum(b[2])}` : '';
  }

  function meanSeries(c, prefix) {
    return {
      group: c.condition,
      kind: 'mean',
      color: c.color,
      points: c.points,
      band: c.band,
      tip: (p) => `${prefix}${c.name}\ntimestep ${fmtSteps(p[0])}: mean return ${fmtNum(p[1])}${bandAt(c, p[0])}`,
    };
  }

  function runSeries(r, color) {
    const who = r.subject ? `subject ${r.subject} · ` : '';
    return {
      group: r.condition,
      kind: 'run',
      color,
      points: r.points,
      band: [],
      tip: (p) => `${r.condition} · ${who}seed ${r.seed} (${r.label})\ntimestep ${fmtSteps(p[0])}: return ${fmtNum(p[1])}`,
    };
  }

  function fig2(container, data, colors) {
    controlBar(container, data.conditions, true);
    const series = data.runs.map((r) => runSeries(r, colors.get(r.condition))).concat(data.fig2.map((c) => meanSeries(c, '')));
    charts.push(
      lineChart(container, {
        id: 'fig2',
        title: 'Fig. 2: evaluation return per condition (hover a curve; mean across runs, band as in the legend)',
        width: 960,
        height: 480,
        xLabel: 'training timesteps',
        yLabel: 'evaluation env return',
        series,
        domain: extent,
      }),
    );
  }

  function fig3(container, data, colors) {
    const names = new Set(data.fig3.flatMap((p) => p.curves.map((c) => c.condition)));
    controlBar(
      container,
      data.conditions.filter((c) => names.has(c.name)),
      false,
    );
    const grid = htmlEl('div', { class: 'panels' }, container);
    const panels = data.fig3.map((p) => {
      const conditions = new Set(p.curves.map((c) => c.condition));
      const runs = data.runs.filter(
        (r) => conditions.has(r.condition) && (r.subject === null || r.subject === p.subject),
      );
      return {
        title: p.title,
        subject: p.subject,
        series: runs
          .map((r) => runSeries(r, colors.get(r.condition)))
          .concat(p.curves.map((c) => meanSeries(c, c.condition === 'sparse' ? 'all sparse seeds: ' : `${p.subject}: `))),
      };
    });
    // One y-axis for every panel, over what is visible in all of them.
    const shared = () => extent(panels.flatMap((p) => p.series.filter(visible)));
    for (const p of panels) {
      const cell = htmlEl('div', {}, grid);
      charts.push(
        lineChart(cell, {
          id: `fig3:${p.subject}`,
          title: p.title,
          width: 360,
          height: 260,
          xLabel: 'timesteps',
          yLabel: 'eval. return',
          series: p.series,
          domain: () => [extent(p.series.filter(visible))[0], shared()[1]],
        }),
      );
    }
  }

  function decoderChart(container, decoders) {
    if (decoders.length === 0) {
      htmlEl('p', {}, container, 'No decoder scores.');
      return;
    }
    const W = Math.max(640, 70 * decoders.length + 200);
    const H = 360;
    const m = { l: 60, r: 150, t: 28, b: 42 };
    const box = { W, H, m };
    const svg = svgEl('svg', { viewBox: `0 0 ${W} ${H}`, role: 'img', 'aria-label': 'decoders' }, container);
    const slot = (W - m.l - m.r) / decoders.length;
    const sy = (y) => H - m.b - y * (H - m.t - m.b);
    const bars = [
      ['balanced accuracy', 'balanced_accuracy', '#1f77b4'],
      ['AUC', 'auc', '#ff7f0e'],
    ];
    const title = 'Decoders: held-out scores per subject (hover a subject; dashed: chance)';
    axes(svg, box, sy, [0, 1], title, 'held-out score');
    svgEl('line', { x1: m.l, x2: W - m.r, y1: sy(0.5), y2: sy(0.5), stroke: '#555', 'stroke-dasharray': '5 4' }, svg);
    decoders.forEach((d, i) => {
      const x = m.l + i * slot;
      bars.forEach(([, field, color], j) => {
        const v = d[field];
        if (!finite(v)) return;
        const w = slot * 0.34;
        const bx = x + slot * 0.14 + j * w;
        svgEl('rect', { x: bx, y: sy(v), width: w, height: sy(0) - sy(v), fill: color, 'data-subject': d.subject }, svg);
      });
      svgEl('text', { class: 'axis', x: x + slot / 2, y: H - m.b + 15, 'text-anchor': 'middle' }, svg).textContent =
        d.subject;
    });
    bars.forEach(([name, , color], j) => {
      svgEl('rect', { x: W - m.r + 12, y: m.t + 8 + j * 20, width: 14, height: 10, fill: color }, svg);
      svgEl('text', { class: 'axis', x: W - m.r + 32, y: m.t + 17 + j * 20 }, svg).textContent = name;
    });
    const tip = (d) =>
      `subject ${d.subject}\nbalanced accuracy ${fmtNum(d.balanced_accuracy)} · AUC ${fmtNum(d.auc)}\n` +
      `TPR ${fmtNum(d.tpr)} · TNR ${fmtNum(d.tnr)}\n${d.epochs} epochs, ${d.error_epochs} error`;
    function hover(clientX, clientY, pageX, pageY) {
      const i = Math.floor((toView(svg, box, clientX, clientY)[0] - m.l) / slot);
      if (i < 0 || i >= decoders.length) hideTip();
      else showTip(tip(decoders[i]), pageX, pageY);
    }
    svg.addEventListener('mousemove', (ev) => hover(ev.clientX, ev.clientY, ev.pageX, ev.pageY));
    svg.addEventListener('mouseleave', hideTip);
    charts.push({
      id: 'decoders',
      redraw: () => {},
      probe: () => moveAt(svg, box, m.l + slot / 2, sy(0.25)),
    });
  }

  // Hovers every chart, then switches the first condition and the per-run curves off and on.
  function selftest() {
    const result = { tooltips: {}, toggle: null };
    for (const c of charts) result.tooltips[c.id] = c.probe('mean');
    const fig2Chart = charts.find((c) => c.id === 'fig2');
    const first = document.querySelector('#fig2 input[data-condition]');
    const runs = document.querySelector('#fig2 input[data-runs]');
    if (fig2Chart && first && runs) {
      const before = fig2Chart.visibleCount();
      first.click();
      const withoutFirst = fig2Chart.visibleCount();
      first.click();
      runs.click();
      const withRuns = fig2Chart.visibleCount();
      result.run_tooltip = fig2Chart.probe('run');
      runs.click();
      result.toggle = { condition: first.dataset.condition, before, without_first: withoutFirst, with_runs: withRuns, after: fig2Chart.visibleCount() };
    }
    hideTip();
    const out = document.getElementById('selftest-result');
    out.textContent = JSON.stringify(result);
    out.hidden = false;
  }

  try {
    const data = JSON.parse(document.getElementById('chart-data').textContent);
    const colors = new Map(data.conditions.map((c) => [c.name, c.color]));
    for (const container of document.querySelectorAll('.chart')) {
      if (container.id === 'fig2') fig2(container, data, colors);
      else if (container.id === 'fig3') fig3(container, data, colors);
      else if (container.id === 'decoders') decoderChart(container, data.decoders);
    }
    if (window.location.hash === '#selftest') selftest();
  } catch (e) {
    errors.push(String((e && e.stack) || e));
  }
  document.body.dataset.charts = String(charts.length);
  recordErrors();
})();
