// The companion's live view: scene.json once, then one snapshot per Server-Sent Event.
// Plain JS, no build step, every URL relative to the page (works behind a proxy's path prefix).
// window.viewStats and window.viewErrors are read by the browser test.
"use strict";
(function () {
  const stats = {
    updates: 0,
    particlesDrawn: 0,
    footprintDrawn: false,
    uav: null,
    entropyPoints: 0,
    videoChanges: 0,
  };
  window.viewStats = stats;
  window.viewErrors = [];
  function report(msg) {
    window.viewErrors.push(String(msg));
    if (window.viewErrors.length > 50) window.viewErrors.shift();
  }
  window.addEventListener("error", (ev) => report(ev.message || "error"));
  window.addEventListener("unhandledrejection", (ev) =>
    report("promise: " + ((ev.reason && ev.reason.message) || ev.reason)));

  const $ = (id) => document.getElementById(id);
  let scene = null;
  let state = null;
  // the slowly growing series come once a second (snapshot.histories); kept between messages
  const hist = {
    path: [],
    entropy: { t: [], h: [] },
    costs: { t: [], predicted: [], bound: [], realised: [] },
    truthPath: [],
  };
  let chartsDirty = true;
  let tablesAt = 0;
  let frameRequested = false;

  // ---- canvases ----------------------------------------------------------------------------
  function fit(canvas) {
    const r = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(r.width * dpr));
    const h = Math.max(1, Math.round(r.height * dpr));
    if (canvas.width !== w || canvas.height !== h) {
      canvas.width = w;
      canvas.height = h;
    }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, r.width, r.height);
    return { ctx: ctx, w: Math.max(1, r.width), h: Math.max(1, r.height) };
  }

  function polyline(ctx, pts, toPx, close) {
    if (!pts || pts.length < 2) return false;
    ctx.beginPath();
    pts.forEach((p, i) => {
      const q = toPx(p[0], p[1]);
      if (i === 0) ctx.moveTo(q[0], q[1]);
      else ctx.lineTo(q[0], q[1]);
    });
    if (close) ctx.closePath();
    return true;
  }

  // ---- the map: local metres, north up, x = east -------------------------------------------
  const view = { n: 0, e: 0, spanN: 0, spanE: 0, ready: false };
  const RECENT_PATH_POINTS = 80; // about 20 s of the path (4 points a second)

  function interest(s) {
    const pts = [];
    const add = (p) => { if (p && isFinite(p[0]) && isFinite(p[1])) pts.push(p); };
    // the roads are the background: the view follows the aircraft and the belief
    if (s.uav) add(s.uav.ne);
    (s.path || []).slice(-RECENT_PATH_POINTS).forEach(add); // the recent path, not the flight
    (s.footprint || []).forEach(add);
    if (s.estimate) s.estimate.ellipse.forEach(add);
    if (s.plan) s.plan.path.forEach(add);
    if (s.truth && s.truth.ne) add(s.truth.ne);
    const pa = s.particles;
    if (pa) for (let i = 0; i < pa.n.length; i += 7) add([pa.n[i], pa.e[i]]);
    if (!pts.length) return null;
    let n0 = Infinity, n1 = -Infinity, e0 = Infinity, e1 = -Infinity;
    pts.forEach((p) => {
      n0 = Math.min(n0, p[0]); n1 = Math.max(n1, p[0]);
      e0 = Math.min(e0, p[1]); e1 = Math.max(e1, p[1]);
    });
    return { n: (n0 + n1) / 2, e: (e0 + e1) / 2, spanN: Math.max(n1 - n0, 200), spanE: Math.max(e1 - e0, 200) };
  }

  function niceLength(m) {
    const p = Math.pow(10, Math.floor(Math.log10(m)));
    for (const k of [5, 2, 1]) if (k * p <= m) return k * p;
    return p;
  }

  // The view moves in steps, not continuously: it is re-framed (1.5x the region of interest)
  // only when that region leaves the middle 80 % of the view or shrinks below a third of it.
  // A still view lets the roads be drawn once into a layer and copied (cheap on a companion
  // computer's browser, and a steady map to read).
  function reframe(box) {
    const inside = view.ready &&
      Math.abs(box.n - view.n) + box.spanN / 2 <= 0.4 * view.spanN &&
      Math.abs(box.e - view.e) + box.spanE / 2 <= 0.4 * view.spanE &&
      Math.max(box.spanN / view.spanN, box.spanE / view.spanE) >= 1 / 3;
    if (inside) return;
    view.n = box.n;
    view.e = box.e;
    view.spanN = 1.5 * box.spanN;
    view.spanE = 1.5 * box.spanE;
    view.ready = true;
  }

  const roadLayer = { canvas: document.createElement("canvas"), key: "" };

  function drawRoads(ctx, w, h, mpp, toPx) {
    if (!scene) return;
    const dpr = window.devicePixelRatio || 1;
    const key = [w, h, dpr, view.n, view.e, mpp].join(",");
    const layer = roadLayer.canvas;
    if (roadLayer.key !== key) {
      layer.width = Math.round(w * dpr);
      layer.height = Math.round(h * dpr);
      const lc = layer.getContext("2d");
      lc.setTransform(dpr, 0, 0, dpr, 0, 0);
      lc.lineCap = "round";
      lc.lineJoin = "round";
      lc.strokeStyle = "#4a505a";
      scene.roads.forEach((r) => {
        lc.lineWidth = Math.max(2, r.width_m / mpp);
        if (polyline(lc, r.points, toPx, false)) lc.stroke();
      });
      roadLayer.key = key;
    }
    ctx.drawImage(layer, 0, 0, w, h);
  }

  function drawMap(s) {
    const { ctx, w, h } = fit($("map"));
    const box = interest(s);
    if (box) reframe(box);
    if (!view.ready) return;
    const mpp = Math.max(view.spanE / w, view.spanN / h);
    const toPx = (n, e) => [w / 2 + (e - view.e) / mpp, h / 2 - (n - view.n) / mpp];

    ctx.lineCap = "round";
    ctx.lineJoin = "round";
    drawRoads(ctx, w, h, mpp, toPx);
    stats.footprintDrawn = false;
    if (polyline(ctx, s.footprint, toPx, true) && s.footprint.length >= 3) {
      ctx.fillStyle = "rgba(255, 214, 10, 0.16)";
      ctx.strokeStyle = "rgba(255, 214, 10, 0.8)";
      ctx.lineWidth = 1;
      ctx.fill();
      ctx.stroke();
      stats.footprintDrawn = true;
    }
    let drawn = 0;
    const pa = s.particles;
    if (pa) {
      // four opacity levels by weight, one path each: a few fills instead of one per particle
      const levels = [new Path2D(), new Path2D(), new Path2D(), new Path2D()];
      for (let i = 0; i < pa.n.length; i++) {
        const q = toPx(pa.n[i], pa.e[i]);
        levels[Math.min(3, Math.floor(4 * pa.a[i]))].rect(q[0] - 1, q[1] - 1, 2.2, 2.2);
        drawn++;
      }
      ctx.fillStyle = "#c77dff";
      levels.forEach((path, k) => {
        ctx.globalAlpha = 0.15 + 0.85 * (k + 0.5) / 4;
        ctx.fill(path);
      });
      ctx.globalAlpha = 1;
    }
    stats.particlesDrawn = drawn;
    if (s.truth) {
      ctx.strokeStyle = "rgba(61, 220, 97, 0.5)";
      ctx.lineWidth = 1;
      if (polyline(ctx, s.truth.path, toPx, false)) ctx.stroke();
      if (s.truth.ne) {
        const q = toPx(s.truth.ne[0], s.truth.ne[1]);
        ctx.fillStyle = "#3ddc61";
        ctx.beginPath();
        ctx.moveTo(q[0], q[1] - 6); ctx.lineTo(q[0] + 6, q[1]);
        ctx.lineTo(q[0], q[1] + 6); ctx.lineTo(q[0] - 6, q[1]);
        ctx.closePath();
        ctx.fill();
      }
    }
    if (s.plan && polyline(ctx, s.plan.path, toPx, false)) {
      ctx.strokeStyle = "#3ee0d0";
      ctx.lineWidth = 2;
      ctx.setLineDash([6, 4]);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.strokeStyle = "#4aa3ff";
    ctx.lineWidth = 1.5;
    // the path comes once a second: join it to the aircraft's position of this update
    const path = s.uav && s.path.length ? s.path.concat([s.uav.ne]) : s.path;
    if (polyline(ctx, path, toPx, false)) ctx.stroke();
    if (s.estimate) {
      ctx.strokeStyle = "#ff4d4d";
      ctx.lineWidth = 1.5;
      if (polyline(ctx, s.estimate.ellipse, toPx, true)) ctx.stroke();
      const q = toPx(s.estimate.ne[0], s.estimate.ne[1]);
      ctx.beginPath();
      ctx.moveTo(q[0] - 6, q[1]); ctx.lineTo(q[0] + 6, q[1]);
      ctx.moveTo(q[0], q[1] - 6); ctx.lineTo(q[0], q[1] + 6);
      ctx.stroke();
    }
    stats.uav = s.uav ? [s.uav.ne[0], s.uav.ne[1]] : null;
    if (s.uav) {
      const q = toPx(s.uav.ne[0], s.uav.ne[1]);
      ctx.save();
      ctx.translate(q[0], q[1]);
      ctx.rotate(s.uav.yaw); // yaw from north toward east = clockwise on a north-up map
      ctx.fillStyle = "#4aa3ff";
      ctx.strokeStyle = "#e8f2ff";
      ctx.lineWidth = 1;
      ctx.beginPath();
      ctx.moveTo(0, -11); ctx.lineTo(7, 8); ctx.lineTo(0, 4); ctx.lineTo(-7, 8);
      ctx.closePath();
      ctx.fill();
      ctx.stroke();
      ctx.restore();
    }
    // scale bar and north arrow
    const len = niceLength(0.2 * w * mpp);
    const px = len / mpp;
    ctx.strokeStyle = ctx.fillStyle = "#d8dde5";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(14, h - 14); ctx.lineTo(14 + px, h - 14);
    ctx.moveTo(14, h - 19); ctx.lineTo(14, h - 9);
    ctx.moveTo(14 + px, h - 19); ctx.lineTo(14 + px, h - 9);
    ctx.stroke();
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(len >= 1000 ? len / 1000 + " km" : len + " m", 18, h - 22);
    ctx.fillText("N", w - 20, 22);
    ctx.beginPath();
    ctx.moveTo(w - 16, 28); ctx.lineTo(w - 16, 50);
    ctx.stroke();
  }

  // ---- charts ------------------------------------------------------------------------------
  function axes(ctx, w, h, x0, x1, y0, y1, unit) {
    ctx.fillStyle = "#8a93a0";
    ctx.font = "10px system-ui, sans-serif";
    ctx.fillText(y1.toFixed(1), 2, 10);
    ctx.fillText(y0.toFixed(1), 2, h - 14);
    ctx.fillText((x0 - x1).toFixed(0) + " " + unit, 30, h - 2);
    ctx.fillText("now", w - 24, h - 2);
  }

  function range(values) {
    let lo = Infinity, hi = -Infinity;
    values.forEach((v) => { if (v !== null && isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } });
    if (!isFinite(lo)) return null;
    if (hi - lo < 1e-6) { lo -= 0.5; hi += 0.5; }
    const pad = 0.08 * (hi - lo);
    return [lo - pad, hi + pad];
  }

  function series(ctx, t, v, X, Y, colour) {
    ctx.strokeStyle = colour;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    let pen = false, count = 0;
    for (let i = 0; i < t.length; i++) {
      if (v[i] === null || !isFinite(v[i])) { pen = false; continue; }
      if (pen) ctx.lineTo(X(t[i]), Y(v[i]));
      else ctx.moveTo(X(t[i]), Y(v[i]));
      pen = true;
      count++;
    }
    ctx.stroke();
    return count;
  }

  function timeAxis(s, w, t) {
    const now = s.time_s !== null ? s.time_s : (t.length ? t[t.length - 1] : 0);
    const t0 = t.length ? Math.min(t[0], now - 10) : now - 10;
    return { t0: t0, now: now, X: (x) => 30 + (w - 36) * (x - t0) / Math.max(now - t0, 1e-6) };
  }

  function drawEntropy(s) {
    const { ctx, w, h } = fit($("entropy-chart"));
    const ent = s.entropy;
    const r = range(ent.h);
    stats.entropyPoints = 0;
    if (!r) return;
    const { t0, now, X } = timeAxis(s, w, ent.t);
    const Y = (y) => 4 + (h - 20) * (1 - (y - r[0]) / (r[1] - r[0]));
    axes(ctx, w, h, t0, now, r[0], r[1], "s");
    stats.entropyPoints = series(ctx, ent.t, ent.h, X, Y, "#c77dff");
  }

  function drawCosts(s) {
    const { ctx, w, h } = fit($("cost-chart"));
    const c = s.costs;
    const lo = c.predicted.map((p, i) => (p === null || c.bound[i] === null ? null : p - c.bound[i]));
    const hi = c.predicted.map((p, i) => (p === null || c.bound[i] === null ? null : p + c.bound[i]));
    const r = range(lo.concat(hi, c.realised));
    if (!r) return;
    const { t0, now, X } = timeAxis(s, w, c.t);
    const Y = (y) => 4 + (h - 20) * (1 - (y - r[0]) / (r[1] - r[0]));
    axes(ctx, w, h, t0, now, r[0], r[1], "s");
    ctx.fillStyle = "rgba(74, 163, 255, 0.22)";
    ctx.beginPath();
    let started = false;
    for (let i = 0; i < c.t.length; i++) {
      if (hi[i] === null) continue;
      if (started) ctx.lineTo(X(c.t[i]), Y(hi[i])); else ctx.moveTo(X(c.t[i]), Y(hi[i]));
      started = true;
    }
    for (let i = c.t.length - 1; i >= 0; i--) if (lo[i] !== null) ctx.lineTo(X(c.t[i]), Y(lo[i]));
    if (started) ctx.fill();
    series(ctx, c.t, c.predicted, X, Y, "#4aa3ff");
    series(ctx, c.t, c.realised, X, Y, "#e8e8e8");
  }

  function drawPDetect(s) {
    const { ctx, w, h } = fit($("pdetect-chart"));
    const p = s.plan ? s.plan.p_detect : [];
    if (!p.length) return;
    const bw = (w - 8) / p.length;
    p.forEach((v, i) => {
      const y = v === null ? 0 : Math.max(0, Math.min(1, v));
      ctx.fillStyle = i === s.plan.best ? "#3ee0d0" : "#4a6a8a";
      ctx.fillRect(4 + i * bw + 1, h - 12 - y * (h - 18), Math.max(1, bw - 2), y * (h - 18));
    });
    ctx.fillStyle = "#8a93a0";
    ctx.font = "10px system-ui, sans-serif";
    ctx.fillText("1", 0, 10);
    ctx.fillText("candidates (best highlighted)", 6, h - 1);
  }

  // ---- tables ------------------------------------------------------------------------------
  function fmt(v) {
    if (v === null || v === undefined) return "-";
    if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(2);
    if (typeof v === "object") return JSON.stringify(v);
    return String(v);
  }

  // tables are built once per set of keys and then only their values change (no re-layout of
  // the whole panel at every update)
  const tables = {};
  function table(title, obj) {
    const keys = Object.keys(obj || {}).sort();
    const sig = keys.join("\u0001");
    let t = tables[title];
    if (!t || t.sig !== sig) {
      const el = document.createElement("table");
      const cap = document.createElement("caption");
      cap.textContent = title;
      el.appendChild(cap);
      const cells = {};
      keys.forEach((k) => {
        const tr = el.insertRow();
        tr.insertCell().textContent = k;
        const b = tr.insertCell();
        b.className = "v";
        cells[k] = b;
      });
      t = tables[title] = { el: el, sig: sig, cells: cells, fresh: true };
    }
    keys.forEach((k) => {
      const text = fmt(obj[k]);
      if (t.cells[k].textContent !== text) t.cells[k].textContent = text;
    });
    return t;
  }

  function drawTables(s) {
    const plan = s.plan || {};
    const det = s.detections || {};
    const summary = {
      frame: s.frame,
      frame_age_s: s.frame_age_s,
      entropy: det.entropy,
      detections: det.count,
      update_ms: det.update_ms,
      particles: s.particles ? s.particles.total : null,
      plan_ms: plan.plan_ms,
      airspeed_cmd: plan.airspeed_cmd,
      n_samples: plan.n_samples,
      sigma_m: s.estimate ? s.estimate.axes_m.map((x) => (x / 2).toFixed(1)).join(" / ") : null,
    };
    const health = s.health || {};
    const parts = [
      table("estimate", summary),
      table("link", health.link),
      table("video", health.video),
      table("loop counters", health.counters),
      table("view feed", s.feed),
      table("view server", s.server),
    ];
    if (parts.some((t) => t.fresh)) {
      $("tables").replaceChildren(...parts.map((t) => t.el));
      parts.forEach((t) => { t.fresh = false; });
    }
  }

  // the particles come as base64 float32 triples (north, east, alpha)
  function unpack(p) {
    if (!p || !p.packed) return null;
    const bytes = Uint8Array.from(atob(p.packed), (c) => c.charCodeAt(0));
    const f = new Float32Array(bytes.buffer);
    const k = p.count;
    const n = new Float32Array(k), e = new Float32Array(k), a = new Float32Array(k);
    for (let i = 0; i < k; i++) { n[i] = f[3 * i]; e[i] = f[3 * i + 1]; a[i] = f[3 * i + 2]; }
    return { n: n, e: e, a: a, total: p.total };
  }

  function merge(s) {
    s.particles = unpack(s.particles);
    if (s.histories) {
      hist.path = s.path || [];
      hist.entropy = s.entropy || hist.entropy;
      hist.costs = s.costs || hist.costs;
      hist.truthPath = (s.truth && s.truth.path) || [];
      chartsDirty = true;
    }
    s.path = hist.path;
    s.entropy = hist.entropy;
    s.costs = hist.costs;
    if (s.truth) s.truth.path = hist.truthPath;
    const planAt = s.plan ? s.plan.time_s : null;
    if (!state || !state.plan || state.plan.time_s !== planAt) chartsDirty = true;
    return s;
  }

  // one draw per animation frame at most; charts when their data changed, tables twice a second
  function schedule() {
    if (frameRequested) return;
    frameRequested = true;
    requestAnimationFrame(() => {
      frameRequested = false;
      if (state) render(state);
    });
  }

  function render(s, all) {
    const now = performance.now();
    const draws = [drawMap];
    if (chartsDirty || all) draws.push(drawEntropy, drawCosts, drawPDetect);
    if (now - tablesAt >= 500 || all) {
      draws.push(drawTables);
      tablesAt = now;
    }
    chartsDirty = false;
    $("engagement").textContent = "engagement: " + (s.engagement || "-");
    $("clock").textContent = "t = " + (s.time_s === null ? "-" : s.time_s.toFixed(1) + " s");
    const status = $("status");
    const stale = s.frame_age_s === null || s.frame_age_s > 2;
    status.textContent = stale ? "no recent frame" : "live";
    status.className = "badge " + (stale ? "stale" : "live");
    for (const draw of draws) {
      try {
        draw(s);
      } catch (e) {
        report(draw.name + ": " + e.message);
      }
    }
  }

  // ---- video: count how often a small sample of the MJPEG image changes ---------------------
  function watchVideo() {
    const img = $("video");
    const sample = document.createElement("canvas");
    sample.width = 64;
    sample.height = 48;
    const sctx = sample.getContext("2d", { willReadFrequently: true });
    let last = null;
    setInterval(() => {
      if (!img.naturalWidth) return;
      try {
        sctx.drawImage(img, 0, 0, 64, 48);
        const d = sctx.getImageData(0, 0, 64, 48).data;
        let sum = 0;
        for (let i = 0; i < d.length; i++) sum = (Math.imul(sum, 31) + d[i]) >>> 0;
        if (last !== null && sum !== last) stats.videoChanges++;
        last = sum;
      } catch (e) {
        report("video sample: " + e.message);
      }
    }, 300);
    img.addEventListener("error", () => {
      setTimeout(() => { img.src = "video.mjpeg?t=" + Date.now(); }, 2000);
    });
  }

  // ---- control (only when the server has it on; the token is typed, never in the page) ------
  function buildControl() {
    const box = document.createElement("fieldset");
    const legend = document.createElement("legend");
    legend.textContent = "control";
    const token = document.createElement("input");
    token.type = "password";
    token.id = "token";
    token.autocomplete = "off";
    token.placeholder = "token (printed at start-up)";
    const out = document.createElement("div");
    out.id = "control-status";
    out.className = "dim";
    box.append(legend, token);
    for (const action of ["engage", "release"]) {
      const b = document.createElement("button");
      b.type = "button";
      b.id = action;
      b.textContent = action[0].toUpperCase() + action.slice(1);
      b.addEventListener("click", () => {
        fetch("control/" + action, {
          method: "POST",
          headers: { Authorization: "Bearer " + token.value },
        }).then((r) => {
          out.textContent = r.ok ? action + " sent" : action + " refused (" + r.status + ")";
        }).catch((e) => { out.textContent = action + ": " + e.message; });
      });
      box.append(b);
    }
    box.append(out);
    $("control-slot").appendChild(box);
  }

  // ---- start -------------------------------------------------------------------------------
  function connect() {
    const es = new EventSource("events");
    es.onopen = () => { $("status").textContent = "connected"; };
    es.onerror = () => {
      $("status").textContent = "reconnecting";
      $("status").className = "badge down";
    };
    es.onmessage = (ev) => {
      let s;
      try {
        s = JSON.parse(ev.data);
      } catch (e) {
        report("update: " + e.message);
        return;
      }
      state = merge(s);
      stats.updates++;
      schedule();
    };
  }

  function start() {
    fetch("scene.json").then((r) => r.json()).then((s) => {
      scene = s;
      if (s.control) buildControl();
      connect();
    }).catch((e) => {
      report("scene: " + e.message);
      setTimeout(start, 2000);
    });
  }

  window.addEventListener("resize", () => { if (state) render(state, true); });
  watchVideo();
  start();
})();
