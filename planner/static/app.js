// uavfl planning console: draws GET /map (and the buildings of GET /scenario) on a canvas, sends
// POST /plan, follows GET /model.
"use strict";

(() => {
  const POLL_MS = 5000;
  const MAP_STEP_M = 100;
  const P0_MIN = 0.01;
  const P0_MAX = 0.99;
  // Plot margins in CSS pixels: room for the km axes (left, bottom) and the colour bar (right).
  // On a narrow window the colour bar loses its rotated title (the legend below names it).
  const WIDE_RIGHT = 96, NARROW_RIGHT = 72;
  const M = { left: 50, right: WIDE_RIGHT, top: 12, bottom: 42 };
  const PATH_COLOUR = "#ff2d55";
  const MIN_DOT_GAP = 9; // px between drawn waypoint dots

  const REASONS = {
    start_in_outage: (p0) => `The start is in outage at P0 = ${fmtP(p0)}: its predicted outage probability is above the threshold.`,
    goal_in_outage: (p0) => `The goal is in outage at P0 = ${fmtP(p0)}: its predicted outage probability is above the threshold.`,
    out_of_area: () => "A point lies outside the planning area.",
    infeasible: (p0) => `No connected route at P0 = ${fmtP(p0)}: the start and the goal are in different connected regions.`,
    start_in_outage_at_confidence: (p0) => `The start's bound is above P0 = ${fmtP(p0)} at this confidence (its predicted outage alone is not).`,
    goal_in_outage_at_confidence: (p0) => `The goal's bound is above P0 = ${fmtP(p0)} at this confidence (its predicted outage alone is not).`,
    infeasible_at_confidence: (p0) => `No route whose bound stays ≤ P0 = ${fmtP(p0)} at this confidence; the predicted outage alone would connect the pair.`,
    uncalibrated: () => "The served model has no calibration, so it has no bound: set Confidence to off (or retrain with held-out measurements).",
    budget_exhausted: () => "The planner used up its time budget before it found a path. Try again, raise P0, or use the fast mode.",
  };

  const $ = (id) => document.getElementById(id);
  // The service's API key (when it was started with one): kept in this browser's localStorage and
  // sent as a bearer token with every API request.
  const KEY_STORE = "uavfl.apiKey";
  function apiKey() { try { return window.localStorage.getItem(KEY_STORE) ?? ""; } catch { return ""; } }
  function api(url, opts = {}) {
    const key = apiKey();
    const headers = { ...(opts.headers ?? {}) };
    if (key) headers.Authorization = `Bearer ${key}`;
    return fetch(url, { ...opts, headers });
  }
  const keyIn = document.getElementById("api-key");
  if (keyIn) {
    keyIn.value = apiKey();
    document.getElementById("key-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      try {
        if (keyIn.value.trim()) window.localStorage.setItem(KEY_STORE, keyIn.value.trim());
        else window.localStorage.removeItem(KEY_STORE);
      } catch { /* storage disabled: the key lasts for this page only */ }
      state.modelVersion = null; // reload model and map with the new key
    });
  }

  const el = {
    canvas: $("map"), hint: $("click-target"), hover: $("hover-readout"),
    form: $("plan-form"), sx: $("start-x"), sy: $("start-y"), gx: $("goal-x"), gy: $("goal-y"),
    p0: $("p0"), p0r: $("p0-range"), mode: $("mode"), budget: $("budget"),
    plan: $("plan-btn"), clear: $("clear-btn"),
    msg: $("message"), msgText: $("message-text"), useP0: $("use-p0-btn"),
    result: $("result"), version: $("model-version"), round: $("model-round"),
    created: $("model-created"), status: $("service-status"),
  };

  const state = {
    grid: null,          // normalised map: {nx, ny, xs, ys, v: Float64Array (row-major, y rows), w, l}
    modelVersion: null,  // version shown on the map
    start: null,         // [x, y] metres
    goal: null,
    path: null,          // waypoints [[x, y], ...] metres
    pathModel: null,     // model version the path was planned with
    next: "start",       // what the next map click sets
    busy: false,
    suggestedP0: null,
    dotEvery: 1,         // waypoint dots drawn: every k-th
    maxBudget: null,     // the service's cap on time_budget_s (GET /model planner.max_budget_s)
    bound: null,         // the bound's grid at state.boundConfidence: Float64Array like grid.v
    boundConfidence: null,
    calibrated: null,    // GET /model planner.calibrated
  };

  // ---------- formatting ----------
  function ordinal(k) {
    const t = k % 100, u = k % 10;
    const suffix = t >= 11 && t <= 13 ? "th" : u === 1 ? "st" : u === 2 ? "nd" : u === 3 ? "rd" : "th";
    return `${k}${suffix}`;
  }
  function fmtP(p) { return Number(p).toFixed(2); }
  function fmtKm(m) { return (m / 1000).toFixed(3).replace(/\.?0+$/, "") || "0"; }
  function fmtDuration(s) {
    const total = Math.round(s);
    const h = Math.floor(total / 3600), m = Math.floor((total % 3600) / 60), sec = total % 60;
    const parts = h ? [`${h} h`, `${m} min`, `${sec} s`] : m ? [`${m} min`, `${sec} s`] : [`${sec} s`];
    return `${parts.join(" ")} (${total.toLocaleString("en-US")} s)`;
  }
  function fmtCreated(iso) {
    const d = new Date(iso);
    if (Number.isNaN(d.getTime())) return String(iso ?? "–");
    return d.toISOString().slice(0, 16).replace("T", " ") + " UTC";
  }

  // ---------- map data ----------
  // Accepts the service's grid JSON: outage as rows over y (ny x nx) or flat with nx/ny, and
  // grid coordinates as xs/ys arrays or as origin + step. Extent from width_m/length_m if given.
  function normaliseMap(j) {
    let rows = j.outage ?? j.values ?? j.grid;
    if (!Array.isArray(rows)) throw new Error("map JSON has no outage grid");
    let nx, ny, v;
    if (Array.isArray(rows[0])) {
      ny = rows.length; nx = rows[0].length;
      v = new Float64Array(nx * ny);
      rows.forEach((row, jy) => row.forEach((val, ix) => { v[jy * nx + ix] = val; }));
    } else {
      nx = j.nx; ny = j.ny;
      if (!(nx * ny === rows.length)) throw new Error("map JSON: flat grid without matching nx, ny");
      v = Float64Array.from(rows);
    }
    const axis = (arr, n, origin, step) => {
      if (Array.isArray(arr) && arr.length === n) return Float64Array.from(arr);
      const out = new Float64Array(n);
      for (let i = 0; i < n; i++) out[i] = origin + i * step;
      return out;
    };
    const step = j.step_m ?? MAP_STEP_M;
    const xs = axis(j.xs ?? j.x, nx, j.x0 ?? step / 2, step);
    const ys = axis(j.ys ?? j.y, ny, j.y0 ?? step / 2, step);
    const dx = nx > 1 ? xs[1] - xs[0] : step, dy = ny > 1 ? ys[1] - ys[0] : step;
    const w = j.width_m ?? j.area?.width_m ?? xs[nx - 1] + dx / 2;
    const l = j.length_m ?? j.area?.length_m ?? ys[ny - 1] + dy / 2;
    return { nx, ny, xs, ys, dx, dy, v, w, l, version: j.model?.version ?? j.version ?? null };
  }

  function outageAt(x, y) {
    const g = state.grid;
    if (!g) return null;
    const ix = Math.min(g.nx - 1, Math.max(0, Math.round((x - g.xs[0]) / g.dx)));
    const iy = Math.min(g.ny - 1, Math.max(0, Math.round((y - g.ys[0]) / g.dy)));
    return g.v[iy * g.nx + ix];
  }

  // ---------- colours ----------
  // Viridis control points; low outage (good coverage) is bright yellow, high outage dark purple.
  const VIRIDIS = [
    [68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
    [31, 158, 137], [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37],
  ];
  function colour(p) {
    const t = Math.min(1, Math.max(0, 1 - p)) * (VIRIDIS.length - 1);
    const i = Math.min(VIRIDIS.length - 2, Math.floor(t)), f = t - i;
    const a = VIRIDIS[i], b = VIRIDIS[i + 1];
    return [0, 1, 2].map((k) => Math.round(a[k] + (b[k] - a[k]) * f));
  }

  // ---------- geometry ----------
  function plotRect() {
    const r = el.canvas.getBoundingClientRect();
    const size = Math.max(1, Math.min(r.width - M.left - M.right, r.height - M.top - M.bottom));
    return { x: M.left, y: M.top, w: size, h: size, cssW: r.width, cssH: r.height };
  }
  function area() {
    return state.grid ? { w: state.grid.w, l: state.grid.l } : { w: 10000, l: 10000 };
  }
  function toPx(pr, x, y) {
    const a = area();
    return [pr.x + (x / a.w) * pr.w, pr.y + (1 - y / a.l) * pr.h];
  }
  function fromPx(pr, px, py) {
    const a = area();
    return [((px - pr.x) / pr.w) * a.w, (1 - (py - pr.y) / pr.h) * a.l];
  }
  function niceStep(span, target) {
    const raw = span / target, mag = 10 ** Math.floor(Math.log10(raw));
    for (const k of [1, 2, 2.5, 5, 10]) if (k * mag >= raw) return k * mag;
    return 10 * mag;
  }

  // ---------- marching squares: segments of the level set outage = p0 ----------
  function contourSegments(g, level) {
    const segs = [];
    const { nx, ny, xs, ys, v } = g;
    const at = (i, j) => v[j * nx + i];
    const lerp = (x0, y0, v0, x1, y1, v1) => {
      const t = v1 === v0 ? 0.5 : (level - v0) / (v1 - v0);
      return [x0 + (x1 - x0) * t, y0 + (y1 - y0) * t];
    };
    for (let j = 0; j < ny - 1; j++) {
      for (let i = 0; i < nx - 1; i++) {
        const a = at(i, j), b = at(i + 1, j), c = at(i + 1, j + 1), d = at(i, j + 1);
        const code = (a > level ? 1 : 0) | (b > level ? 2 : 0) | (c > level ? 4 : 0) | (d > level ? 8 : 0);
        if (code === 0 || code === 15) continue;
        const x0 = xs[i], x1 = xs[i + 1], y0 = ys[j], y1 = ys[j + 1];
        const bottom = () => lerp(x0, y0, a, x1, y0, b);
        const right = () => lerp(x1, y0, b, x1, y1, c);
        const top = () => lerp(x1, y1, c, x0, y1, d);
        const left = () => lerp(x0, y1, d, x0, y0, a);
        const centreAbove = (a + b + c + d) / 4 > level;
        switch (code) {
          case 1: case 14: segs.push([left(), bottom()]); break;
          case 2: case 13: segs.push([bottom(), right()]); break;
          case 3: case 12: segs.push([left(), right()]); break;
          case 4: case 11: segs.push([right(), top()]); break;
          case 6: case 9: segs.push([bottom(), top()]); break;
          case 7: case 8: segs.push([left(), top()]); break;
          case 5: // a and c above: saddle, resolved by the cell centre
            if (centreAbove) { segs.push([left(), top()]); segs.push([bottom(), right()]); }
            else { segs.push([left(), bottom()]); segs.push([right(), top()]); }
            break;
          case 10: // b and d above
            if (centreAbove) { segs.push([left(), bottom()]); segs.push([right(), top()]); }
            else { segs.push([left(), top()]); segs.push([bottom(), right()]); }
            break;
          default: break;
        }
      }
    }
    return segs;
  }

  // ---------- drawing ----------
  let baseImage = null; // offscreen canvas with one pixel per grid cell, rebuilt when P0 changes
  let baseKey = "";

  function currentP0() {
    const p = Number(el.p0.value);
    return Number.isFinite(p) && p >= P0_MIN && p <= P0_MAX ? p : null;
  }

  function buildBase(g, p0) {
    const key = `${state.modelVersion}|${p0}`;
    if (baseImage && key === baseKey) return baseImage;
    const off = document.createElement("canvas");
    off.width = g.nx; off.height = g.ny;
    const ctx = off.getContext("2d");
    const img = ctx.createImageData(g.nx, g.ny);
    for (let j = 0; j < g.ny; j++) {
      for (let i = 0; i < g.nx; i++) {
        const p = g.v[j * g.nx + i];
        let [r, gg, b] = colour(p);
        if (p0 !== null && p > p0) { // in outage at P0: mix towards grey so it reads as "no go"
          r = Math.round(r * 0.45 + 70); gg = Math.round(gg * 0.45 + 70); b = Math.round(b * 0.45 + 70);
        }
        const k = ((g.ny - 1 - j) * g.nx + i) * 4; // image row 0 is the top = largest y
        img.data[k] = r; img.data[k + 1] = gg; img.data[k + 2] = b; img.data[k + 3] = 255;
      }
    }
    ctx.putImageData(img, 0, 0);
    baseImage = off; baseKey = key;
    return off;
  }

  // The plot is square: as wide as the panel allows, and short enough that the whole map is
  // visible in the window (1280x800), but never smaller than 240 px (narrow windows scroll).
  function sizeCanvas() {
    const c = el.canvas;
    const wrapW = c.parentElement.clientWidth;
    M.right = wrapW < 520 ? NARROW_RIGHT : WIDE_RIGHT;
    let plot = wrapW - M.left - M.right;
    if (window.innerWidth > 900) { // side-by-side layout: keep the whole map in the window
      const docTop = c.getBoundingClientRect().top + window.scrollY;
      const byHeight = window.innerHeight - docTop - 104; // room for the hint, note and legend
      plot = Math.max(240, Math.min(plot, byHeight - M.top - M.bottom));
    }
    plot = Math.max(120, plot);
    const w = `${Math.floor(plot + M.left + M.right)}px`, h = `${Math.floor(plot + M.top + M.bottom)}px`;
    if (c.style.width !== w) c.style.width = w;
    if (c.style.height !== h) c.style.height = h;
  }

  function draw() {
    const c = el.canvas;
    const dpr = window.devicePixelRatio || 1;
    sizeCanvas();
    const r = c.getBoundingClientRect();
    const wantW = Math.round(r.width * dpr), wantH = Math.round(r.height * dpr);
    if (c.width !== wantW || c.height !== wantH) { c.width = wantW; c.height = wantH; }
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, r.width, r.height);
    const pr = plotRect();
    const g = state.grid;
    const p0 = currentP0();

    ctx.fillStyle = "#e8e8e8";
    ctx.fillRect(pr.x, pr.y, pr.w, pr.h);
    if (g) {
      const img = buildBase(g, p0);
      const [ax, ay] = toPx(pr, g.xs[0] - g.dx / 2, g.ys[g.ny - 1] + g.dy / 2);
      const [bx, by] = toPx(pr, g.xs[g.nx - 1] + g.dx / 2, g.ys[0] - g.dy / 2);
      ctx.save();
      ctx.beginPath(); ctx.rect(pr.x, pr.y, pr.w, pr.h); ctx.clip();
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(img, ax, ay, bx - ax, by - ay);
      drawBuildings(ctx, pr);
      if (p0 !== null) drawContour(ctx, pr, contourSegments(g, p0));
      if (p0 !== null) drawBoundContour(ctx, pr, p0);
      ctx.restore();
    }
    drawAxes(ctx, pr);
    drawColourBar(ctx, pr, p0);
    drawPath(ctx, pr);
    drawMarker(ctx, pr, state.start, "#1a7f37", "S");
    drawMarker(ctx, pr, state.goal, "#cf222e", "G");
    // Plot geometry in CSS pixels for whoever needs to map area metres to the canvas (tests).
    c.dataset.plot = [pr.x, pr.y, pr.w, pr.h].map((v) => v.toFixed(2)).join(",");
    c.dataset.area = `${area().w},${area().l}`;
    c.dataset.ready = g ? "1" : "0";
    c.dataset.pathPoints = state.path ? String(state.path.length) : "0";
    updateWaypointNote();
  }

  function drawContour(ctx, pr, segs) {
    const stroke = (style, width) => {
      ctx.beginPath();
      for (const [p, q] of segs) {
        const [x0, y0] = toPx(pr, p[0], p[1]);
        const [x1, y1] = toPx(pr, q[0], q[1]);
        ctx.moveTo(x0, y0); ctx.lineTo(x1, y1);
      }
      ctx.strokeStyle = style; ctx.lineWidth = width; ctx.lineCap = "round"; ctx.stroke();
    };
    stroke("rgba(0,0,0,0.75)", 3.2); // dark halo keeps the white line visible on yellow
    stroke("#ffffff", 1.6);
  }

  function drawAxes(ctx, pr) {
    const a = area();
    ctx.strokeStyle = "#333"; ctx.lineWidth = 1;
    ctx.strokeRect(pr.x + 0.5, pr.y + 0.5, pr.w - 1, pr.h - 1);
    ctx.fillStyle = "#222"; ctx.font = "12px system-ui, 'DejaVu Sans', sans-serif";
    const tick = (span) => niceStep(span / 1000, pr.w < 320 ? 4 : 8);
    const sx = tick(a.w), sy = tick(a.l);
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    for (let k = 0; k <= a.w / 1000 + 1e-9; k += sx) {
      const [px] = toPx(pr, k * 1000, 0);
      ctx.beginPath(); ctx.moveTo(px, pr.y + pr.h); ctx.lineTo(px, pr.y + pr.h + 5); ctx.stroke();
      ctx.fillText(String(+k.toFixed(2)), px, pr.y + pr.h + 7);
    }
    ctx.fillText("x (km)", pr.x + pr.w / 2, pr.y + pr.h + 24);
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    for (let k = 0; k <= a.l / 1000 + 1e-9; k += sy) {
      const [, py] = toPx(pr, 0, k * 1000);
      ctx.beginPath(); ctx.moveTo(pr.x - 5, py); ctx.lineTo(pr.x, py); ctx.stroke();
      ctx.fillText(String(+k.toFixed(2)), pr.x - 7, py);
    }
    ctx.save();
    ctx.translate(13, pr.y + pr.h / 2); ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center"; ctx.fillText("y (km)", 0, 0);
    ctx.restore();
  }

  function drawColourBar(ctx, pr, p0) {
    const x = pr.x + pr.w + 24, w = 14, y = pr.y, h = pr.h;
    for (let k = 0; k < h; k++) {
      const [r, g, b] = colour(1 - k / (h - 1)); // top = outage 1
      ctx.fillStyle = `rgb(${r},${g},${b})`;
      ctx.fillRect(x, y + k, w, 1.5);
    }
    ctx.strokeStyle = "#333"; ctx.lineWidth = 1; ctx.strokeRect(x + 0.5, y + 0.5, w - 1, h - 1);
    ctx.fillStyle = "#222"; ctx.font = "11px system-ui, 'DejaVu Sans', sans-serif";
    ctx.textAlign = "left"; ctx.textBaseline = "middle";
    for (const t of [0, 0.25, 0.5, 0.75, 1]) {
      const py = y + (1 - t) * h;
      ctx.beginPath(); ctx.moveTo(x + w, py); ctx.lineTo(x + w + 4, py); ctx.stroke();
      ctx.fillText(t.toFixed(2), x + w + 6, py);
    }
    if (p0 !== null) { // mark the chosen threshold on the bar
      const py = y + (1 - p0) * h;
      ctx.strokeStyle = "#000"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(x - 3, py); ctx.lineTo(x + w + 3, py); ctx.stroke();
      ctx.fillStyle = "#000"; ctx.textAlign = "right"; ctx.font = "bold 10px system-ui, 'DejaVu Sans', sans-serif";
      ctx.fillText("P0", x - 4, py);
    }
    if (M.right === WIDE_RIGHT) {
      ctx.save();
      ctx.translate(x + w + 50, y + h / 2); ctx.rotate(-Math.PI / 2);
      ctx.textAlign = "center"; ctx.fillStyle = "#222";
      ctx.fillText("predicted outage probability", 0, 0);
      ctx.restore();
    }
  }

  function drawPath(ctx, pr) {
    const pts = state.path;
    if (!pts || pts.length < 2) return;
    const line = (style, width) => {
      ctx.beginPath();
      pts.forEach(([x, y], k) => {
        const [px, py] = toPx(pr, x, y);
        if (k === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
      });
      ctx.strokeStyle = style; ctx.lineWidth = width; ctx.lineJoin = "round"; ctx.stroke();
    };
    line("#ffffff", 5);
    line(PATH_COLOUR, 2.5);
    // Waypoints as dots at least MIN_DOT_GAP px apart: at 25 m spacing on a 10 km map every
    // waypoint would be a dot 1-2 px from the next and hide the line, so then every k-th is shown.
    const a = area();
    let len = 0;
    for (let k = 1; k < pts.length; k++) len += Math.hypot(pts[k][0] - pts[k - 1][0], pts[k][1] - pts[k - 1][1]);
    const gapPx = (len / (pts.length - 1)) / a.w * pr.w;
    const every = Math.max(1, Math.ceil(MIN_DOT_GAP / Math.max(gapPx, 1e-6)));
    ctx.fillStyle = "#111"; ctx.strokeStyle = "#fff"; ctx.lineWidth = 1;
    pts.forEach(([x, y], k) => {
      if (k % every !== 0 && k !== pts.length - 1) return;
      const [px, py] = toPx(pr, x, y);
      ctx.beginPath(); ctx.arc(px, py, 2.2, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    });
    state.dotEvery = every;
  }

  function drawMarker(ctx, pr, p, fill, label) {
    if (!p) return;
    const [px, py] = toPx(pr, p[0], p[1]);
    ctx.beginPath(); ctx.arc(px, py, 8, 0, 2 * Math.PI);
    ctx.fillStyle = fill; ctx.fill();
    ctx.lineWidth = 2; ctx.strokeStyle = "#fff"; ctx.stroke();
    ctx.fillStyle = "#fff"; ctx.font = "bold 10px system-ui, 'DejaVu Sans', sans-serif";
    ctx.textAlign = "center"; ctx.textBaseline = "middle";
    ctx.fillText(label, px, py + 0.5);
  }

  // ---------- buildings of the served model's scenario (GET /scenario) ----------
  // Fetched once per scenario (sha256 from GET /model), drawn over the outage colours and under
  // the contour and the path; a world without buildings draws none and hides the legend entry.
  const BUILDING_RGB = "20, 20, 20";
  const BUILDING_ALPHA = [0.2, 0.3, 0.4, 0.5]; // by height quarter of the tallest: darker = taller
  const bld = { sha: null, cols: null, count: 0, sent: 0, maxH: 0, layer: null, layerKey: "" };

  async function loadBuildings(sha) {
    if (sha && sha === bld.sha) return;
    let j = null;
    try {
      const resp = await api("scenario");
      if (!resp.ok) throw new Error(`GET /scenario answered HTTP ${resp.status}`);
      j = await resp.json();
    } catch (err) { // the map still works without the buildings layer: say so in the legend
      console.warn(`buildings not loaded: ${err.message ?? err}`);
    }
    const b = j?.buildings;
    bld.sha = j ? sha : null;
    bld.count = b?.count ?? 0; bld.sent = b?.sent ?? 0; bld.maxH = b?.max_height_m ?? 0;
    bld.cols = bld.sent ? ["x0", "y0", "x1", "y1", "height_m"].map((k) => Float64Array.from(b[k])) : null;
    bld.layer = null;
    updateBuildingsLegend(j !== null);
  }

  function buildingsShown() { return Boolean(bld.cols) && $("show-buildings")?.checked !== false; }

  function updateBuildingsLegend(loaded) {
    const box = $("buildings-legend");
    if (!box) return;
    box.hidden = !bld.count;
    const n = bld.count.toLocaleString("en-US");
    const tall = `up to ${Math.round(bld.maxH)} m, darker = taller`;
    $("buildings-count").textContent = !loaded ? "(unavailable)"
      : bld.sent < bld.count ? `(${n}, the tallest ${bld.sent.toLocaleString("en-US")} shown; ${tall})`
        : `(${n}; ${tall})`;
  }

  // One offscreen layer per plot size (device pixels): 30,000 rectangles are drawn once, not on
  // every redraw (P0 slider, clicks).
  function buildingsLayer(pr, dpr) {
    const w = Math.max(1, Math.round(pr.w * dpr)), h = Math.max(1, Math.round(pr.h * dpr));
    const a = area();
    const key = `${bld.sha}|${w}|${h}|${a.w}|${a.l}`;
    if (bld.layer && bld.layerKey === key) return bld.layer;
    const off = document.createElement("canvas");
    off.width = w; off.height = h;
    const ctx = off.getContext("2d");
    const [x0, y0, x1, y1, hh] = bld.cols;
    const top = bld.maxH > 0 ? bld.maxH : 1;
    BUILDING_ALPHA.forEach((alpha, q) => {
      ctx.beginPath();
      for (let k = 0; k < bld.sent; k++) {
        const cls = Math.min(BUILDING_ALPHA.length - 1, Math.floor((hh[k] / top) * BUILDING_ALPHA.length));
        if (cls !== q) continue;
        const px = (x0[k] / a.w) * w, py = (1 - y1[k] / a.l) * h;
        ctx.rect(px, py, Math.max(1, ((x1[k] - x0[k]) / a.w) * w), Math.max(1, ((y1[k] - y0[k]) / a.l) * h));
      }
      ctx.fillStyle = `rgba(${BUILDING_RGB}, ${alpha})`;
      ctx.fill();
    });
    bld.layer = off; bld.layerKey = key;
    return off;
  }

  function drawBuildings(ctx, pr) {
    const shown = buildingsShown();
    el.canvas.dataset.buildings = shown ? String(bld.sent) : "0";
    if (!shown) return;
    ctx.drawImage(buildingsLayer(pr, window.devicePixelRatio || 1), pr.x, pr.y, pr.w, pr.h);
  }

  // ---------- coordinates typed by the operator ----------
  // A value in km; a trailing unit "km" or "m" is accepted and converted. Returns metres or an error.
  function parseCoord(raw, name, extent) {
    const s = String(raw).trim().replace(",", ".");
    if (s === "") return { error: `${name} is empty: type a number in km or click the map.` };
    const m = /^([-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?)\s*(km|m)?$/i.exec(s);
    if (!m) return { error: `${name} "${raw}" is not a number (km, e.g. 2.5 or 2500 m).` };
    const metres = Number(m[1]) * ((m[2] || "km").toLowerCase() === "m" ? 1 : 1000);
    if (!Number.isFinite(metres)) return { error: `${name} "${raw}" is not a finite number.` };
    if (metres < 0 || metres > extent) {
      return { error: `${name} = ${fmtKm(metres)} km is outside the area (0–${fmtKm(extent)} km).` };
    }
    return { value: metres };
  }

  function readPoint(xIn, yIn, label) {
    const a = area();
    const px = parseCoord(xIn.value, `${label} x`, a.w);
    const py = parseCoord(yIn.value, `${label} y`, a.l);
    xIn.setAttribute("aria-invalid", px.error ? "true" : "false");
    yIn.setAttribute("aria-invalid", py.error ? "true" : "false");
    const errors = [px.error, py.error].filter(Boolean);
    return errors.length ? { errors, first: px.error ? xIn : yIn } : { value: [px.value, py.value] };
  }

  function readP0() {
    const s = String(el.p0.value).trim();
    const p = Number(s);
    const ok = s !== "" && Number.isFinite(p) && p >= P0_MIN && p <= P0_MAX;
    el.p0.setAttribute("aria-invalid", ok ? "false" : "true");
    return ok ? { value: p } : { errors: [`P0 must be a number from ${P0_MIN} to ${P0_MAX}.`], first: el.p0 };
  }

  // Optional: empty means the service's default; otherwise 0 < budget <= the service's cap.
  function readBudget() {
    const s = String(el.budget.value).trim().replace(",", ".");
    if (s === "") { el.budget.setAttribute("aria-invalid", "false"); return { value: null }; }
    const b = /^(?:\d+\.?\d*|\.\d+)$/.test(s) ? Number(s) : NaN;
    const cap = state.maxBudget ?? Infinity;
    const ok = Number.isFinite(b) && b > 0 && b <= cap;
    el.budget.setAttribute("aria-invalid", ok ? "false" : "true");
    if (ok) return { value: b };
    const range = Number.isFinite(cap) ? `above 0 and at most ${cap} s` : "above 0";
    return { errors: [`Time budget "${el.budget.value}" must be a number of seconds ${range}.`], first: el.budget };
  }

  function setPointInputs(which, p) {
    const [xIn, yIn] = which === "start" ? [el.sx, el.sy] : [el.gx, el.gy];
    xIn.value = p ? fmtKm(p[0]) : ""; yIn.value = p ? fmtKm(p[1]) : "";
    xIn.setAttribute("aria-invalid", "false"); yIn.setAttribute("aria-invalid", "false");
  }

  // ---------- messages and results ----------
  function showMessage(lines, kind = "error", suggestP0 = null) {
    el.msgText.replaceChildren(...lines.map((t, k) => {
      const node = document.createElement(k === 0 ? "strong" : "span");
      node.textContent = t;
      const wrap = document.createElement("span");
      wrap.style.display = "block";
      wrap.append(node);
      return wrap;
    }));
    el.msg.dataset.kind = kind;
    el.msg.hidden = false;
    state.suggestedP0 = suggestP0;
    if (suggestP0 !== null) {
      el.useP0.textContent = `Use P0 = ${fmtP(suggestP0)}`;
      el.useP0.hidden = false;
    } else {
      el.useP0.hidden = true;
    }
  }
  function hideMessage() { el.msg.hidden = true; el.useP0.hidden = true; state.suggestedP0 = null; }

  function showResult(res) {
    $("r-length").textContent = `${(res.length_m / 1000).toFixed(2)} km (${Math.round(res.length_m).toLocaleString("en-US")} m)`;
    $("r-time").textContent = fmtDuration(res.flight_time_s);
    $("r-waypoints").textContent = String(res.waypoints.length);
    updateWaypointNote();
    $("r-outage").textContent = `${Number(res.max_outage).toFixed(3)} (P0 ${fmtP(currentP0() ?? 0)})`;
    $("r-step").textContent = `${Number(res.max_step_m).toFixed(1)} m`;
    showBoundResult(res);
    $("r-planning").textContent = `${Math.round(res.planning_ms)} ms`;
    $("r-mode").textContent = `${res.mode} / ${res.iterations}`;
    updateResultModel();
    el.result.hidden = false;
  }
  function updateWaypointNote() {
    const node = $("path-note");
    if (!state.path) { node.textContent = ""; return; }
    const n = state.path.length;
    node.textContent = state.dotEvery > 1
      ? `Path: ${n} waypoints; dots mark every ${ordinal(state.dotEvery)} (too dense to show all at this size).`
      : `Path: ${n} waypoints, each marked by a dot.`;
  }

  function updateResultModel() {
    const node = $("r-model");
    if (!state.pathModel) { node.textContent = "–"; return; }
    const stale = state.modelVersion && state.pathModel.version !== state.modelVersion;
    node.textContent = `${state.pathModel.version} (round ${state.pathModel.round})` +
      (stale ? " — older than the loaded model; plan again" : "");
  }

  // Least feasible P0 rounded up to the field's 0.01 step, so the suggestion is feasible itself.
  function suggestion(minP0) {
    if (typeof minP0 !== "number" || !Number.isFinite(minP0)) return null;
    const up = Math.ceil(minP0 * 100 - 1e-9) / 100;
    const s = Math.max(P0_MIN, up < minP0 ? up + 0.01 : up);
    return s <= P0_MAX ? Number(s.toFixed(2)) : null;
  }

  function explain422(detail, p0) {
    if (detail && typeof detail === "object" && !Array.isArray(detail) && detail.reason) {
      const words = REASONS[detail.reason] ? REASONS[detail.reason](p0) : `The service refused the request (${detail.reason}).`;
      const lines = [words];
      if (detail.message) lines.push(`Service: ${detail.message}`);
      const minP0 = detail.min_feasible_p0;
      // A suggestion only where raising P0 is what helps: not for a budget the planner ran out of
      // on a pair that is already connected at the chosen P0.
      const s = typeof minP0 === "number" && minP0 > p0 ? suggestion(minP0) : null;
      if (typeof minP0 === "number" && minP0 > p0) {
        lines.push(s !== null
          ? `The least P0 that makes this pair feasible is ${minP0.toFixed(3)}.`
          : `This pair needs P0 ≥ ${minP0.toFixed(3)}, above the allowed maximum ${P0_MAX}.`);
      } else if (typeof minP0 === "number") {
        lines.push(`The pair is connected at this P0 (from P0 = ${minP0.toFixed(3)}): a larger time budget should find a path.`);
      }
      showMessage(lines, "error", s);
      return;
    }
    if (Array.isArray(detail)) { // request validation: FastAPI's list of {loc, msg}
      const lines = ["The service refused the request:"];
      for (const d of detail.slice(0, 6)) {
        const loc = Array.isArray(d.loc) ? d.loc.filter((x) => x !== "body").join(".") : "";
        lines.push(`${loc || "request"}: ${d.msg ?? JSON.stringify(d)}`);
      }
      showMessage(lines);
      return;
    }
    showMessage(["The service refused the request.", JSON.stringify(detail)]);
  }

  // ---------- planning ----------
  async function plan() {
    if (state.busy) return;
    hideMessage();
    const s = readPoint(el.sx, el.sy, "Start");
    const g = readPoint(el.gx, el.gy, "Goal");
    const p = readP0();
    const b = readBudget();
    const errors = [s, g, p, b].flatMap((r) => r.errors || []);
    if (errors.length) {
      showMessage(["Not sent: please fix the highlighted fields.", ...errors]);
      (s.first || g.first || p.first || b.first).focus();
      return;
    }
    state.start = s.value; state.goal = g.value;
    draw();
    const body = { start: s.value, goal: g.value, p0: p.value, mode: el.mode.value, seed: 0 };
    if (b.value !== null) body.time_budget_s = b.value;
    body.confidence = readConfidence();
    state.busy = true;
    el.plan.disabled = true;
    el.plan.textContent = "Planning…";
    el.canvas.dataset.planning = "1";
    try {
      const resp = await api("plan", {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
      });
      let json = null;
      try { json = await resp.json(); } catch { json = null; }
      if (resp.ok && json && Array.isArray(json.waypoints)) {
        state.path = json.waypoints;
        state.pathModel = json.model ?? null;
        showResult(json);
      } else if ((resp.status === 409 || resp.status === 422) && json) {
        state.path = null; state.pathModel = null; el.result.hidden = true;
        explain422(json.detail, p.value);
      } else {
        state.path = null; el.result.hidden = true;
        const why = json?.detail?.message ?? (json ? JSON.stringify(json.detail ?? json) : "");
        const hint = resp.status === 401 ? ["Enter the service's API key at the top of the page."] : [];
        showMessage([`The planning service answered HTTP ${resp.status}.`, why, ...hint]);
      }
    } catch (err) {
      showMessage(["Could not reach the planning service.", String(err)]);
    } finally {
      state.busy = false;
      el.plan.disabled = false;
      el.plan.textContent = "Plan";
      el.canvas.dataset.planning = "0";
      draw();
    }
  }

  // ---------- model and map loading ----------
  async function loadMap() {
    const c = readConfidence();
    const resp = await api(`map?step_m=${MAP_STEP_M}${c === null ? "" : `&confidence=${c}`}`);
    if (!resp.ok) throw new Error(`GET /map answered HTTP ${resp.status}`);
    const j = await resp.json();
    const g = normaliseMap(j);
    state.grid = g;
    setBoundGrid(j, g);
    document.querySelectorAll(".area-w").forEach((n) => { n.textContent = fmtKm(g.w); });
    document.querySelectorAll(".area-l").forEach((n) => { n.textContent = fmtKm(g.l); });
    baseImage = null;
  }

  function setStatus(stateName, text) { el.status.dataset.state = stateName; el.status.textContent = text; }

  async function poll() {
    try {
      const resp = await api("model", { cache: "no-store" });
      if (resp.status === 401) {
        setStatus("error", "API key required: enter it at the top of the page");
        return;
      }
      if (resp.status === 503) { // the service runs but has no usable model yet
        let why = "";
        try { why = (await resp.json()).detail?.message ?? ""; } catch { why = ""; }
        setStatus("error", `no model loaded${why ? `: ${why}` : ""}`);
        return;
      }
      if (!resp.ok) throw new Error(`GET /model answered HTTP ${resp.status}`);
      const meta = await resp.json();
      if (meta.version !== state.modelVersion || !state.grid) {
        await loadMap();
        await loadBuildings(meta.scenario_sha256);
        state.modelVersion = meta.version;
        el.version.textContent = meta.version ?? "?";
        el.round.textContent = String(meta.round ?? "?");
        el.created.textContent = fmtCreated(meta.created_at);
        el.created.title = `scenario ${meta.scenario_name ?? "?"} (${(meta.scenario_sha256 ?? "").slice(0, 12)})`;
        state.maxBudget = meta.planner?.max_budget_s ?? null;
        setCalibrated(meta.planner?.calibrated ?? null);
        $("budget-default").textContent = String(meta.planner?.default_budget_s ?? "–");
        $("budget-max").textContent = String(meta.planner?.max_budget_s ?? "–");
        el.canvas.dataset.version = meta.version ?? "";
        updateResultModel();
        draw();
      }
      setStatus("ok", "service ok");
    } catch (err) {
      setStatus("error", `service unreachable (${err.message ?? err})`);
    } finally {
      setTimeout(poll, POLL_MS);
    }
  }

  // ---------- the calibrated bound: confidence control, its contour, the result's numbers ----------
  const BOUND_COLOUR = "#ff9500";
  const confIn = $("confidence"), showBoundIn = $("show-bound");

  // The confidence to send: a number in (0.5, 1), or null (off: the predicted outage alone).
  function readConfidence() {
    const v = confIn ? confIn.value : "off";
    const c = Number(v);
    return v === "off" || !Number.isFinite(c) ? null : c;
  }

  function setBoundGrid(j, g) {
    const rows = j.bound;
    if (!Array.isArray(rows) || rows.length !== g.ny) { state.bound = null; state.boundConfidence = null; return; }
    const v = new Float64Array(g.nx * g.ny);
    rows.forEach((row, jy) => row.forEach((val, ix) => { v[jy * g.nx + ix] = val; }));
    state.bound = v; state.boundConfidence = j.confidence ?? null;
  }

  // A model without calibration has no bound: the control falls back to off and says why.
  function setCalibrated(cal) {
    state.calibrated = cal;
    const note = $("confidence-note");
    if (!confIn) return;
    for (const o of confIn.options) o.disabled = cal === false && o.value !== "off";
    if (cal === false) {
      confIn.value = "off";
      note.textContent = "The served model has no calibration: only off is available.";
    } else {
      note.textContent = "";
    }
  }

  function drawBoundContour(ctx, pr, p0) {
    const g = state.grid;
    if (!g || !state.bound || !showBoundIn || !showBoundIn.checked || readConfidence() === null) {
      el.canvas.dataset.boundSegments = "0";
      return;
    }
    const segs = contourSegments({ ...g, v: state.bound }, p0);
    ctx.save();
    ctx.beginPath();
    for (const [p, q] of segs) {
      const [x0, y0] = toPx(pr, p[0], p[1]);
      const [x1, y1] = toPx(pr, q[0], q[1]);
      ctx.moveTo(x0, y0); ctx.lineTo(x1, y1);
    }
    ctx.setLineDash([5, 3]);
    ctx.strokeStyle = BOUND_COLOUR; ctx.lineWidth = 2; ctx.lineCap = "butt"; ctx.stroke();
    ctx.restore();
    el.canvas.dataset.boundSegments = String(segs.length); // for tests and screen readers' summary
    el.canvas.dataset.boundConfidence = String(state.boundConfidence ?? "");
  }

  function showBoundResult(res) {
    const c = res.confidence;
    $("r-bound").textContent = c === null || c === undefined || res.max_bound === null
      ? "– (confidence off)"
      : `${Number(res.max_bound).toFixed(3)} (confidence ${c})`;
    const t = Number(res.expected_outage_time_s);
    $("r-expected").textContent = Number.isFinite(t) ? `${t.toFixed(1)} s` : "–";
  }

  if (confIn) {
    confIn.addEventListener("change", async () => {
      state.path = null; el.result.hidden = true; hideMessage();
      try { await loadMap(); } catch (err) { showMessage(["Could not load the map.", String(err)]); }
      draw();
    });
  }
  if (showBoundIn) showBoundIn.addEventListener("change", () => draw());

  // ---------- events ----------
  function setClickTarget(which) {
    state.next = which;
    el.hint.textContent = which;
  }

  el.canvas.addEventListener("click", (ev) => {
    const r = el.canvas.getBoundingClientRect();
    const pr = plotRect();
    const [x, y] = fromPx(pr, ev.clientX - r.left, ev.clientY - r.top);
    const a = area();
    if (x < 0 || y < 0 || x > a.w || y > a.l) return; // clicks on the axes or colour bar
    const p = [Math.round(x), Math.round(y)]; // metre precision is plenty for a 25 m step
    if (state.next === "start") {
      state.start = p; setPointInputs("start", p); setClickTarget("goal");
    } else {
      state.goal = p; setPointInputs("goal", p); setClickTarget("start");
    }
    state.path = null; el.result.hidden = true; hideMessage();
    draw();
  });

  el.canvas.addEventListener("mousemove", (ev) => {
    const r = el.canvas.getBoundingClientRect();
    const [x, y] = fromPx(plotRect(), ev.clientX - r.left, ev.clientY - r.top);
    const a = area();
    if (x < 0 || y < 0 || x > a.w || y > a.l) { el.hover.textContent = ""; return; }
    const p = outageAt(x, y);
    el.hover.textContent = `x ${(x / 1000).toFixed(2)} km, y ${(y / 1000).toFixed(2)} km` +
      (p === null ? "" : `, predicted outage ${p.toFixed(2)}`);
  });
  el.canvas.addEventListener("mouseleave", () => { el.hover.textContent = ""; });

  // Typed coordinates move the markers as soon as they parse; errors are reported on Plan.
  for (const [which, xIn, yIn] of [["start", el.sx, el.sy], ["goal", el.gx, el.gy]]) {
    const update = () => {
      const a = area();
      const px = parseCoord(xIn.value, "x", a.w), py = parseCoord(yIn.value, "y", a.l);
      state[which] = px.error || py.error ? null : [px.value, py.value];
      state.path = null;
      draw();
    };
    xIn.addEventListener("change", update);
    yIn.addEventListener("change", update);
  }

  function setP0(value, from) {
    if (from !== el.p0) el.p0.value = fmtP(value);
    if (from !== el.p0r) el.p0r.value = String(value);
    draw();
  }
  el.p0r.addEventListener("input", () => setP0(Number(el.p0r.value), el.p0r));
  el.p0.addEventListener("input", () => {
    const p = currentP0();
    if (p !== null) setP0(p, el.p0);
  });

  $("show-buildings")?.addEventListener("change", () => draw());
  el.form.addEventListener("submit", (ev) => { ev.preventDefault(); plan(); });
  el.useP0.addEventListener("click", () => {
    if (state.suggestedP0 === null) return;
    setP0(state.suggestedP0, null);
    plan();
  });
  el.clear.addEventListener("click", () => {
    state.start = state.goal = state.path = state.pathModel = null;
    setPointInputs("start", null); setPointInputs("goal", null);
    el.result.hidden = true; hideMessage(); setClickTarget("start");
    draw();
    el.sx.focus();
  });

  if (window.ResizeObserver) new ResizeObserver(() => draw()).observe(el.canvas.parentElement);
  window.addEventListener("resize", draw);

  draw();
  poll();
})();
