// edgefbg live viewer page: draws the newest view model the server pushes on /ws.
// Plain 2-D canvas, no library, nothing fetched from outside the viewer.
// The state of the page is window.edgefbg (read by tests and benchmarks):
//   connected, status, nodata, frames, fps (draws/s), draw_ms (time per draw, smoothed),
//   msg_hz (frames received/s),
//   frame (newest view model), spectra (newest triplet), shown (what the last draw showed),
//   canvasVariance(id) (luminance variance of a canvas, 0 for a blank one),
//   colorPixels(id, '#rrggbb') (pixels of about that colour, e.g. colors.shape).
'use strict';

const S = window.edgefbg = {
  connected: false, status: 'connecting', nodata: [], frames: 0, spectraFrames: 0,
  fps: 0, draw_ms: 0, msg_hz: 0, frame: null, spectra: null, shown: null,
  config: { trail_s: 2.0, stale_s: 1.0 },
};
const COLORS = { shape: '#d1495b', truth: '#6b7780', trail: '#7b2cbf', x: '#d62728', y: '#2ca02c', z: '#1f77b4' };
const SPECTRUM_COLORS = ['#9ecae1', '#3182bd', '#08306b'];
const trail = [];
const drawTimes = [];
const frameTimes = [];
let dirty = true;
let spectraDirty = true;
let bounds = null;
const layers = {};

// ---- connection -------------------------------------------------------------------------

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { S.connected = true; dirty = true; };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === 'hello') S.config = m;
    else if (m.type === 'frame') onFrame(m);
    else if (m.type === 'spectra') { S.spectra = m; S.spectraFrames++; spectraDirty = true; }
    dirty = true;
  };
  ws.onclose = () => {
    S.connected = false; S.status = 'disconnected'; dirty = true;
    setTimeout(connect, 1000);
  };
}

function prune(times, now, span) {
  while (times.length && times[0] < now - span) times.shift();
}

function onFrame(m) {
  const now = performance.now();
  S.frame = m; S.frames++; S.status = m.status; S.nodata = m.nodata;
  frameTimes.push(now); prune(frameTimes, now, 1000); S.msg_hz = frameTimes.length;
  if (m.shape && m.tip_mm && (!trail.length || trail[trail.length - 1].stamp !== m.shape.stamp_ns)) {
    trail.push({ t: now, stamp: m.shape.stamp_ns, p: m.tip_mm });
  }
  while (trail.length && trail[0].t < now - 1000 * S.config.trail_s) trail.shift();
  for (const pts of [m.shape && m.shape.points_mm, m.truth && m.truth.points_mm]) {
    for (const p of pts || []) {
      if (p.some((v) => v === null)) continue;
      if (!bounds) bounds = { lo: p.slice(), hi: p.slice() };
      for (let k = 0; k < 3; k++) {
        bounds.lo[k] = Math.min(bounds.lo[k], p[k]);
        bounds.hi[k] = Math.max(bounds.hi[k], p[k]);
      }
    }
  }
}

// ---- vector helpers ---------------------------------------------------------------------

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const unit = (a) => { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; };
const valid = (p) => p && p.every((v) => v !== null && Number.isFinite(v));
const fmt = (v, d = 1) => (v === null || v === undefined || !Number.isFinite(v) ? '–' : v.toFixed(d));
// a replayed bag keeps its recorded stamps: its "latency" is the recording's age, shown in s
const fmtMs = (a, b) => (Math.max(a, b) > 1e4 ? `${fmt(a / 1e3, 0)} / ${fmt(b / 1e3, 0)} s (old stamps?)`
  : `${fmt(a, 2)} / ${fmt(b, 2)} ms`);

// ---- 3-D view: orbit camera, perspective, z up --------------------------------------------

// The camera looks at the centre of everything shown so far (bounds only grow, so the view
// does not jump with each frame) from a distance that fits it; the mouse orbits and zooms.
const HOME = { az: -2.25, el: 0.45, zoom: 1.0 };
const cam = { ...HOME };

// Bounds of what was shown, rounded out to 50 mm: the camera and the grid move in steps.
function box() {
  const lo = bounds ? bounds.lo : [0, -150, -150], hi = bounds ? bounds.hi : [300, 150, 150];
  return { lo: lo.map((v) => 50 * Math.floor(v / 50)), hi: hi.map((v) => 50 * Math.ceil(v / 50)) };
}

function camera(W, H) {
  const { lo, hi } = box();
  const target = [0, 1, 2].map((k) => (Math.min(lo[k], 0) + Math.max(hi[k], 0)) / 2);
  const radius = Math.max(150, Math.hypot(...[0, 1, 2].map((k) => Math.max(hi[k], 0) - Math.min(lo[k], 0))) / 2);
  const dist = 2.6 * radius * cam.zoom;
  const ce = Math.cos(cam.el), se = Math.sin(cam.el);
  const back = [ce * Math.cos(cam.az), ce * Math.sin(cam.az), se];
  const f = back.map((v) => -v);
  const r = unit(cross(f, [0, 0, 1]));
  const u = cross(r, f);
  const C = target.map((v, k) => v + back[k] * dist);
  const focal = H / (2 * Math.tan(0.5 * 45 * Math.PI / 180));
  return (p) => {
    const v = sub(p, C);
    const z = dot(v, f);
    if (z < 1) return null;
    return [W / 2 + focal * dot(v, r) / z, H / 2 - focal * dot(v, u) / z];
  };
}

function polyline(ctx, proj, pts, color, width, dots) {
  ctx.strokeStyle = color; ctx.fillStyle = color; ctx.lineWidth = width;
  ctx.beginPath();
  let pen = false;
  for (const p of pts) {
    const q = valid(p) ? proj(p) : null;
    if (!q) { pen = false; continue; }
    if (pen) ctx.lineTo(q[0], q[1]); else ctx.moveTo(q[0], q[1]);
    pen = true;
  }
  ctx.stroke();
  if (!dots) return;
  pts.forEach((p, i) => {
    const q = valid(p) ? proj(p) : null;
    if (!q) return;
    ctx.beginPath(); ctx.arc(q[0], q[1], i === pts.length - 1 ? dots + 2 : dots, 0, 2 * Math.PI); ctx.fill();
  });
}

function gridRange() {
  const { lo, hi } = box();
  const ext = Math.max(150, Math.abs(lo[1]) + 50, Math.abs(hi[1]) + 50);
  return { x0: Math.min(-50, lo[0] - 50), x1: Math.max(350, hi[0] + 50), y0: -ext, y1: ext };
}

// Grids, axes, labels and legends change only with the camera and the (rounded) bounds: each
// is painted once into an off-screen canvas and copied, so a frame draws only the data.
function cachedLayer(name, key, W, H, paint) {
  const layer = layers[name];
  if (layer && layer.key === key) return layer.canvas;
  const canvas = (layer && layer.canvas) || document.createElement('canvas');
  canvas.width = W; canvas.height = H;
  paint(canvas.getContext('2d'));
  layers[name] = { key, canvas };
  return canvas;
}

function paintBackdrop(ctx, W, H, proj) {
  const g = gridRange();
  ctx.fillStyle = '#fbfcfd'; ctx.fillRect(0, 0, W, H);
  ctx.font = '11px system-ui, sans-serif';
  for (let x = g.x0; x <= g.x1; x += 50) {
    polyline(ctx, proj, [[x, g.y0, 0], [x, g.y1, 0]], x % 100 === 0 ? '#c9d1d8' : '#e3e8ec', 1, 0);
    const q = proj([x, g.y1 + 12, 0]);
    if (q && x % 100 === 0) { ctx.fillStyle = '#6b7780'; ctx.fillText(`${x} mm`, q[0] - 14, q[1]); }
  }
  for (let y = g.y0; y <= g.y1; y += 50) {
    polyline(ctx, proj, [[g.x0, y, 0], [g.x1, y, 0]], y % 100 === 0 ? '#c9d1d8' : '#e3e8ec', 1, 0);
    const q = proj([g.x1 + 12, y, 0]);
    if (q && y % 100 === 0) { ctx.fillStyle = '#6b7780'; ctx.fillText(`y ${y}`, q[0], q[1]); }
  }
  for (const [k, name] of [[0, 'x'], [1, 'y'], [2, 'z']]) {
    const end = [0, 0, 0]; end[k] = 60;
    polyline(ctx, proj, [[0, 0, 0], end], COLORS[name], 3, 0);
    const q = proj(end.map((v) => v * 1.2));
    if (q) { ctx.fillStyle = COLORS[name]; ctx.font = 'bold 13px system-ui'; ctx.fillText(name, q[0] - 4, q[1] + 4); }
  }
  ctx.font = '12px system-ui, sans-serif';
  [['inferred shape (21 points)', COLORS.shape], ['mocap ground truth', COLORS.truth],
    [`tip trail (${S.config.trail_s} s)`, COLORS.trail]].forEach(([text, color], i) => {
    ctx.fillStyle = color; ctx.fillRect(10, 12 + 18 * i, 14, 4); ctx.fillText(text, 30, 18 + 18 * i);
  });
}

function draw3d() {
  const cv = document.getElementById('view3d'), ctx = cv.getContext('2d');
  const W = cv.width, H = cv.height, proj = camera(W, H);
  const key = JSON.stringify([cam, box(), W, H, S.config.trail_s]);
  ctx.drawImage(cachedLayer('view3d', key, W, H, (c) => paintBackdrop(c, W, H, proj)), 0, 0);
  const m = S.frame;
  if (m && m.truth) polyline(ctx, proj, m.truth.points_mm, COLORS.truth, 2, 2.5);
  const now = performance.now();
  for (let i = 1; i < trail.length; i++) {
    const age = (now - trail[i].t) / (1000 * S.config.trail_s);
    ctx.globalAlpha = Math.max(0, 1 - age);
    polyline(ctx, proj, [trail[i - 1].p, trail[i].p], COLORS.trail, 2, 0);
  }
  ctx.globalAlpha = 1;
  if (m && m.shape) polyline(ctx, proj, m.shape.points_mm, COLORS.shape, 3, 3);
  if (S.status === 'no data' || S.status === 'disconnected') {
    ctx.fillStyle = 'rgba(198, 40, 40, 0.85)'; ctx.font = 'bold 22px system-ui';
    const text = S.status === 'disconnected' ? 'VIEWER DISCONNECTED' : `NO DATA on ${S.nodata.join(', ')}`;
    ctx.fillText(text, W / 2 - ctx.measureText(text).width / 2, H - 24);
  }
}

// ---- projections like last_shape.png ------------------------------------------------------

function axesBox(ctx, W, H, title) {
  ctx.fillStyle = '#fff'; ctx.fillRect(0, 0, W, H);
  ctx.fillStyle = '#1d2328'; ctx.font = '600 12px system-ui'; ctx.fillText(title, 6, 14);
}

function drawProjection(id, i, j) {
  const cv = document.getElementById(id), ctx = cv.getContext('2d');
  const W = cv.width, H = cv.height, pad = 38, names = 'xyz';
  const { lo, hi } = box();
  const ci = (lo[i] + hi[i]) / 2, cj = (lo[j] + hi[j]) / 2;
  const span = Math.max(hi[i] - lo[i], (hi[j] - lo[j]) * (W - pad) / (H - pad), 100) * 1.15;
  const s = (W - pad - 8) / span;
  const X = (v) => pad + (W - pad - 8) / 2 + (v - ci) * s;
  const Y = (v) => (H - pad) / 2 + 8 - (v - cj) * s;
  ctx.drawImage(cachedLayer(id, JSON.stringify([lo, hi]), W, H, (c) => {
    axesBox(c, W, H, `${names[i]}${names[j]}`.toUpperCase() + ' (mm)');
    c.font = '10px system-ui'; c.lineWidth = 1;
    const step = span > 500 ? 100 : 50;
    for (let v = step * Math.ceil((ci - span / 2) / step); v <= ci + span / 2; v += step) {
      c.strokeStyle = '#e3e8ec'; c.beginPath(); c.moveTo(X(v), 18); c.lineTo(X(v), H - pad); c.stroke();
      c.fillStyle = '#6b7780'; c.fillText(String(v), X(v) - 8, H - pad + 12);
    }
    const spanJ = (H - pad - 18) / s;
    for (let v = step * Math.ceil((cj - spanJ / 2) / step); v <= cj + spanJ / 2; v += step) {
      c.strokeStyle = '#e3e8ec'; c.beginPath(); c.moveTo(pad, Y(v)); c.lineTo(W - 8, Y(v)); c.stroke();
      c.fillStyle = '#6b7780'; c.fillText(String(v), pad - 4 - c.measureText(String(v)).width, Y(v) + 3);
    }
    c.fillStyle = '#4a555e'; c.fillText(`${names[i]} (mm)`, W / 2, H - 4);
    c.save(); c.translate(9, H / 2 + 14); c.rotate(-Math.PI / 2); c.fillText(`${names[j]} (mm)`, 0, 0); c.restore();
  }), 0, 0);
  const proj = (p) => [X(p[i]), Y(p[j])];
  const m = S.frame;
  if (m && m.truth) polyline(ctx, proj, m.truth.points_mm, COLORS.truth, 1.5, 2);
  if (m && m.shape) polyline(ctx, proj, m.shape.points_mm, COLORS.shape, 2, 2);
}

// ---- spectra ----------------------------------------------------------------------------

function drawSpectra() {
  const cv = document.getElementById('spectra'), ctx = cv.getContext('2d');
  const W = cv.width, H = cv.height, L = 52, B = 30, T = 20;
  const sp = S.spectra;
  axesBox(ctx, W, H, sp ? `spectra (counts), peak ${fmt(sp.peak, 0)}` : 'spectra: none received');
  if (!sp) return;
  const wl = sp.wavelengths_nm, w0 = wl[0], w1 = wl[wl.length - 1];
  const top = Math.max(1000, 1.1 * (sp.peak || 0));
  const X = (w) => L + (w - w0) / (w1 - w0) * (W - L - 8);
  const Y = (c) => H - B - Math.max(0, Math.min(1, c / top)) * (H - B - T);
  ctx.font = '10px system-ui'; ctx.lineWidth = 1;
  for (let w = 10 * Math.ceil(w0 / 10); w <= w1; w += 10) {
    ctx.strokeStyle = '#e3e8ec'; ctx.beginPath(); ctx.moveTo(X(w), T); ctx.lineTo(X(w), H - B); ctx.stroke();
    ctx.fillStyle = '#6b7780'; ctx.fillText(`${w}`, X(w) - 9, H - B + 12);
  }
  const ystep = Math.pow(10, Math.floor(Math.log10(top / 2)));
  for (let c = 0; c <= top; c += ystep * (top / ystep > 6 ? 2 : 1)) {
    ctx.strokeStyle = '#e3e8ec'; ctx.beginPath(); ctx.moveTo(L, Y(c)); ctx.lineTo(W - 8, Y(c)); ctx.stroke();
    ctx.fillStyle = '#6b7780'; ctx.fillText(`${c}`, 4, Y(c) + 3);
  }
  ctx.fillStyle = '#4a555e'; ctx.fillText('wavelength (nm)', W / 2 - 30, H - 4);
  if (top > 65535) {
    ctx.strokeStyle = '#c62828'; ctx.setLineDash([4, 3]); ctx.beginPath();
    ctx.moveTo(L, Y(65535)); ctx.lineTo(W - 8, Y(65535)); ctx.stroke(); ctx.setLineDash([]);
  }
  sp.counts.forEach((row, k) => {
    ctx.strokeStyle = SPECTRUM_COLORS[k % 3]; ctx.lineWidth = 1.5; ctx.beginPath();
    let pen = false;
    row.forEach((c, b) => {
      if (c === null) { pen = false; return; }
      if (pen) ctx.lineTo(X(wl[b]), Y(c)); else ctx.moveTo(X(wl[b]), Y(c));
      pen = true;
    });
    ctx.stroke();
  });
  ctx.fillStyle = SPECTRUM_COLORS[0]; ctx.fillText('oldest', W - 130, 13);
  ctx.fillStyle = SPECTRUM_COLORS[1]; ctx.fillRect(W - 96, 8, 12, 4);
  ctx.fillStyle = SPECTRUM_COLORS[2]; ctx.fillText('newest', W - 80, 13);
}

// ---- numbers and alerts -----------------------------------------------------------------

function setText(id, text) {
  const el = document.getElementById(id);
  if (el.textContent !== text) el.textContent = text;
}

function drawNumbers() {
  const m = S.frame;
  const pill = document.getElementById('status');
  pill.textContent = S.status; pill.className = `pill ${S.status.replace(' ', '')}`;
  setText('banner', S.status === 'no data' ? `no data on ${S.nodata.join(', ')}` : '');
  setText('n-page', `${S.fps} fps, ${S.msg_hz} updates/s`);
  if (!m) return;
  const tip = m.tip_mm;
  setText('n-tip', tip ? `[${tip.map((v) => fmt(v)).join(', ')}]` : '–');
  setText('n-err', m.tip_error_n ? `${fmt(m.tip_error_mm)} mm (median ${fmt(m.tip_error_median_mm)}, n ${m.tip_error_n})` : 'no ground truth paired');
  setText('n-rate', `${fmt(m.rate_in_hz, 0)} / ${fmt(m.rate_out_hz, 0)} Hz`);
  setText('n-lat', m.latency_ms ? fmtMs(m.latency_ms.p50, m.latency_ms.p99) : '–');
  const inf = m.inference[0];
  setText('n-nodelat', inf ? fmtMs(inf.latency_p50_ms, inf.latency_p99_ms) : 'no /diagnostics from infer');
  setText('n-rej', inf ? `${fmt(inf.rejected, 0)} / ${fmt(inf.dropped, 0)}` : '–');
  setText('n-model', inf ? inf.model_id : '–');
  const drv = m.drivers[0];
  setText('n-driver', drv ? `${drv.backend} ${drv.state}, ${fmt(drv.rate_hz, 0)} Hz, ${fmt(drv.saturated, 0)} saturated` : '–');
  const list = document.getElementById('alerts');
  const html = m.alerts.map((a) => `<li class="${a.level}"></li>`).join('');
  if (list.dataset.key !== JSON.stringify(m.alerts)) {
    list.innerHTML = html;
    m.alerts.forEach((a, k) => { list.children[k].textContent = a.text; });
    list.dataset.key = JSON.stringify(m.alerts);
  }
  S.shown = {
    status: S.status, nodata: S.nodata.slice(), tip_mm: tip, stamp_ns: m.shape ? m.shape.stamp_ns : null,
    rate_in_hz: m.rate_in_hz, rate_out_hz: m.rate_out_hz, tip_error_median_mm: m.tip_error_median_mm,
    model_id: inf ? inf.model_id : null, seq: m.seq,
  };
}

// ---- loop, mouse, test hooks ------------------------------------------------------------

function render(now) {
  if (dirty) {
    dirty = false;
    const t0 = performance.now();
    draw3d();
    drawProjection('proj-xy', 0, 1); drawProjection('proj-xz', 0, 2); drawProjection('proj-yz', 1, 2);
    if (spectraDirty) { spectraDirty = false; drawSpectra(); }
    drawNumbers();
    drawTimes.push(now); prune(drawTimes, now, 1000); S.fps = drawTimes.length;
    S.draw_ms = 0.9 * (S.draw_ms || 0) + 0.1 * (performance.now() - t0);
  }
  requestAnimationFrame(render);
}

S.canvasVariance = (id) => {
  const cv = document.getElementById(id);
  const px = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
  let sum = 0, sum2 = 0;
  const n = px.length / 4;
  for (let k = 0; k < px.length; k += 4) {
    const y = 0.299 * px[k] + 0.587 * px[k + 1] + 0.114 * px[k + 2];
    sum += y; sum2 += y * y;
  }
  return sum2 / n - (sum / n) ** 2;
};

S.colorPixels = (id, hex, tol = 40) => {
  const cv = document.getElementById(id);
  const px = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
  const rgb = [1, 3, 5].map((k) => parseInt(hex.slice(k, k + 2), 16));
  let n = 0;
  for (let k = 0; k < px.length; k += 4) {
    if (Math.abs(px[k] - rgb[0]) + Math.abs(px[k + 1] - rgb[1]) + Math.abs(px[k + 2] - rgb[2]) <= tol) n++;
  }
  return n;
};
S.colors = COLORS;

function mouse() {
  const cv = document.getElementById('view3d');
  let drag = null;
  cv.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; cv.setPointerCapture(e.pointerId); });
  cv.addEventListener('pointerup', () => { drag = null; });
  cv.addEventListener('pointermove', (e) => {
    if (!drag) return;
    cam.az -= 0.008 * (e.clientX - drag[0]);
    cam.el = Math.max(-1.5, Math.min(1.5, cam.el + 0.008 * (e.clientY - drag[1])));
    drag = [e.clientX, e.clientY]; dirty = true;
  });
  cv.addEventListener('wheel', (e) => {
    e.preventDefault();
    cam.zoom = Math.max(0.2, Math.min(5, cam.zoom * Math.exp(0.001 * e.deltaY))); dirty = true;
  }, { passive: false });
  cv.addEventListener('dblclick', () => { Object.assign(cam, HOME); dirty = true; });
}

mouse();
connect();
requestAnimationFrame(render);
