/* shoal view: the page of one run (plain JS + canvas, no dependencies, works offline).

   Data: GET run.json = {info, start, count, end, live, status, run_id, frames[start:]}; a live
   page then follows GET events (Server-Sent Events, each message the same shape) until the end
   record, and becomes the run's replay. A frame (coordinator/view/replay.py Frame.to_json) is
   {t, s, p: [[id, x, y, heading]] as logged, g: group per pose, pl: pilot ids, ep: epoch,
   ph: phase, tg: [[id, state 0 hidden | 1 pending | 2 captured, by, at_tick]], ev: events,
   gh: [[id, x, y, heading]] last poses of dead robots, late}.

   Contract: after every frame it draws, the page sets window.shoal = {tick, time_s, poses,
   groups: [[id, group]], pilots, epoch, phase, targets: [[id, state, by, at]], ghosts, playing,
   following, speed, fps, draw_ms, live, ended, end, first_tick, last_tick, frames, index,
   live_frames, followed_ticks, draws, status, run_id, events}. poses is the logged list itself.
   URL: ?tick=T (start there), paused=1, speed=S, trails=N|-1|0, links=1, sensing=1, labels=0|1.
*/
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const query = new URLSearchParams(location.search);
  const STATES = ["hidden", "pending", "captured"];
  const TRAIL_ALPHA = 0.55;
  const paleCache = new Map();
  /* hex as if drawn at alpha a on white, as an opaque colour: alpha blending is the costly part of
     software rasterisation (measured: 100 robots' trails at alpha 0.55 cost ~15 fps) */
  function pale(hex, a = TRAIL_ALPHA) {
    const key = hex + a;
    let out = paleCache.get(key);
    if (!out) {
      const n = parseInt(hex.slice(1), 16), mix = (v) => Math.round(255 - (255 - v) * a);
      out = `rgb(${mix(n >> 16)},${mix((n >> 8) & 255)},${mix(n & 255)})`;
      paleCache.set(key, out);
    }
    return out;
  }

  const S = {
    info: null, frames: [], ticks: [], hist: new Map(), events: [], end: null, live: false,
    status: "loading", runId: null,
    idx: 0, playing: false, follow: false, speed: 1, acc: 0,
    opts: { trails: 150, links: false, sensing: false, labels: true },
    draws: 0, drawStamps: [], drawMs: 0, fps: 0, liveFrames: 0, followed: 0, lastFollowed: null,
    dirty: true, tlDirty: true, bgKey: "", panelKey: "",
  };
  let palette = ["#1f77b4"], noGroup = "#9aa0a6", pilotColour = "#f5c400", tlKinds = new Set();

  const world = $("world"), wctx = world.getContext("2d");
  const tl = $("timeline"), tctx = tl.getContext("2d");
  const bg = document.createElement("canvas"), bgctx = bg.getContext("2d");
  const tlbg = document.createElement("canvas"), tlbgctx = tlbg.getContext("2d");
  let view = { sc: 1, ox: 0, oy: 0, W: 0, H: 0, dpr: 1 };

  const colourOf = (g) => (g === null || g === undefined || g < 0 ? noGroup : palette[g % palette.length]);
  const X = (x) => view.ox + x * view.sc;
  const Y = (y) => view.oy - y * view.sc;
  const fmtS = (s) => (s === null || s === undefined ? "-" : s.toFixed(1) + " s");

  // -- data ---------------------------------------------------------------------------------
  function setInfo(info) {
    S.info = info;
    palette = info.colours.groups; noGroup = info.colours.none; pilotColour = info.colours.pilot;
    tlKinds = new Set(info.timeline_kinds);
    const who = [info.scenario, "seed " + info.seed, [info.method, info.runtime, info.clock].filter(Boolean).join(" / ")];
    $("title").textContent = "shoal view · " + who.join(" · ");
    document.title = "shoal · " + info.scenario;
    $("comm-r").textContent = info.comm_radius_m === null ? "not in this log" : info.comm_radius_m + " m";
    $("sense-r").textContent = info.sensing_radius_m === null ? "not in this log" : info.sensing_radius_m + " m";
    $("links").disabled = info.comm_radius_m === null;
    $("sensing").disabled = info.sensing_radius_m === null;
    const many = info.robots.length > 30;
    if (!query.has("labels")) S.opts.labels = !many;
    if (!query.has("sensing")) S.opts.sensing = !many && info.sensing_radius_m !== null;
    syncOptionInputs();
    S.bgKey = ""; S.tlDirty = true; S.dirty = true;
  }

  function ingest(f, fromStream) {
    const n = S.ticks.length;
    if (n && f.t <= S.ticks[n - 1]) return;  // a duplicate (a reconnecting stream)
    S.frames.push(f); S.ticks.push(f.t);
    for (const p of f.p) {
      if (p[1] === null || p[2] === null) continue;
      let h = S.hist.get(p[0]);
      if (!h) { h = { t: [], x: [], y: [] }; S.hist.set(p[0], h); }
      h.t.push(f.t); h.x.push(p[1]); h.y.push(p[2]);
    }
    for (const e of f.ev) if (tlKinds.has(e.kind)) S.events.push(e);
    if (fromStream) S.liveFrames++;
    S.tlDirty = true;
    if (S.follow) S.dirty = true;
  }

  function apply(m, fromStream) {
    if (m.info && !S.info) setInfo(m.info);
    if (m.run_id) S.runId = m.run_id;
    const have = S.frames.length - m.start;
    for (let i = Math.max(0, have); i < m.frames.length; i++) ingest(m.frames[i], fromStream);
    if (typeof m.status === "string") S.status = m.status;
    if (m.end && !S.end) onEnd(m.end);
    S.dirty = true;
    updateBadge();
  }

  function onEnd(end) {
    S.end = end;
    if (S.follow) { S.follow = false; S.playing = false; S.idx = Math.max(0, S.frames.length - 1); }
    S.dirty = true; S.tlDirty = true;
  }

  function openStream() {
    const es = new EventSource("events?from=" + S.frames.length);
    es.onmessage = (ev) => {
      let m;
      try { m = JSON.parse(ev.data); } catch (e) { return; }
      apply(m, true);
      if (S.end) es.close();
    };
    es.onerror = () => {
      if (S.end) { es.close(); return; }
      S.status = "stream interrupted, reconnecting"; updateBadge();
    };
  }

  // -- time ---------------------------------------------------------------------------------
  function indexOfTick(t) {  // last index whose tick <= t (0 if none)
    let lo = 0, hi = S.ticks.length - 1, best = 0;
    while (lo <= hi) {
      const mid = (lo + hi) >> 1;
      if (S.ticks[mid] <= t) { best = mid; lo = mid + 1; } else hi = mid - 1;
    }
    return best;
  }
  function seekIndex(i, keepPlaying) {
    if (!S.frames.length) return;
    S.idx = Math.max(0, Math.min(S.frames.length - 1, i));
    S.follow = false; S.acc = 0;
    if (!keepPlaying) S.playing = false;
    S.dirty = true;
  }
  const liveRunning = () => S.live && !S.end;
  function togglePlay() {
    if (S.follow || S.playing) { S.follow = false; S.playing = false; }
    else {
      if (S.idx >= S.frames.length - 1 && !liveRunning()) S.idx = 0;
      S.playing = true; S.acc = 0;
    }
    S.dirty = true;
  }
  function toEnd() {
    if (liveRunning()) { S.follow = true; S.playing = false; S.idx = S.frames.length - 1; S.dirty = true; }
    else seekIndex(S.frames.length - 1);
  }

  let lastNow = null;
  function loop(now) {
    const dt = lastNow === null ? 0 : Math.min((now - lastNow) / 1000, 0.25);
    lastNow = now;
    const n = S.frames.length;
    if (n && S.info) {
      if (S.follow) {
        if (S.idx !== n - 1) { S.idx = n - 1; S.dirty = true; }
      } else if (S.playing) {
        S.acc += (dt * S.speed) / S.info.dt_s;
        const steps = Math.floor(S.acc);
        if (steps > 0) { S.acc -= steps; S.idx = Math.min(n - 1, S.idx + steps); }
        S.dirty = true;  // a playing page draws every animation frame: that is what fps measures
        if (S.idx >= n - 1 && !liveRunning()) S.playing = false;
      }
      if (S.dirty) { draw(now); S.dirty = false; }
    } else if (S.dirty) { publish(null, now); S.dirty = false; }
    requestAnimationFrame(loop);
  }

  // -- drawing: world -----------------------------------------------------------------------
  function resize() {
    const dpr = window.devicePixelRatio || 1;
    const W = world.clientWidth, H = world.clientHeight;
    if (W !== view.W || H !== view.H || dpr !== view.dpr) {
      world.width = Math.max(1, Math.round(W * dpr)); world.height = Math.max(1, Math.round(H * dpr));
      bg.width = world.width; bg.height = world.height;
      view.W = W; view.H = H; view.dpr = dpr; S.bgKey = "";
    }
    const [w, h] = S.info.world, m = 26;
    const sc = Math.max(0.1, Math.min((W - 2 * m) / w, (H - 2 * m) / h));
    view.sc = sc; view.ox = (W - w * sc) / 2 + 0.5 * sc; view.oy = (H + h * sc) / 2 - 0.5 * sc;
  }

  function background(phase) {
    const key = `${view.W}x${view.H}@${view.dpr}:${phase}`;
    if (key === S.bgKey) return;
    S.bgKey = key;
    const c = bgctx, [w, h] = S.info.world;
    c.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    c.fillStyle = "#e9ecef"; c.fillRect(0, 0, view.W, view.H);
    c.fillStyle = "#ffffff"; c.fillRect(X(-0.5), Y(h - 0.5), w * view.sc, h * view.sc);
    const step = w > 150 || h > 150 ? 20 : 10;
    c.strokeStyle = "#edf0f2"; c.lineWidth = 1; c.beginPath();
    for (let x = 0; x < w; x += step) { c.moveTo(X(x), Y(-0.5)); c.lineTo(X(x), Y(h - 0.5)); }
    for (let y = 0; y < h; y += step) { c.moveTo(X(-0.5), Y(y)); c.lineTo(X(w - 0.5), Y(y)); }
    c.stroke();
    c.fillStyle = "#8a939c"; c.font = "10px system-ui, sans-serif"; c.textAlign = "center"; c.textBaseline = "top";
    for (let x = 0; x < w; x += step) c.fillText(String(x), X(x), Y(-0.5) + 3);
    c.textAlign = "right"; c.textBaseline = "middle";
    for (let y = 0; y < h; y += step) c.fillText(String(y), X(-0.5) - 4, Y(y));
    c.strokeStyle = "#5c6670"; c.lineWidth = 1.2; c.strokeRect(X(-0.5), Y(h - 0.5), w * view.sc, h * view.sc);
    for (const o of S.info.obstacles) {
      const active = o.phase <= phase;
      c.fillStyle = active ? "#2b2f33" : "rgba(120,128,136,0.16)";
      c.strokeStyle = "#7b848d"; c.setLineDash(active ? [] : [4, 3]);
      for (const [x0, y0, x1, y1] of o.rects) {
        c.fillRect(X(x0), Y(y1), (x1 - x0) * view.sc, (y1 - y0) * view.sc);
        if (!active) c.strokeRect(X(x0), Y(y1), (x1 - x0) * view.sc, (y1 - y0) * view.sc);
      }
      c.setLineDash([]);
      if (!active && o.rects.length) {
        const r = o.rects[0];
        c.fillStyle = "#69737d"; c.textAlign = "left"; c.textBaseline = "bottom";
        c.fillText("obstacle, phase " + o.phase, X(r[0]), Y(r[3]) - 2);
      }
    }
  }

  function star(c, x, y, r) {
    c.beginPath();
    for (let i = 0; i < 10; i++) {
      const a = -Math.PI / 2 + (i * Math.PI) / 5, rr = i % 2 ? r * 0.45 : r;
      if (i) c.lineTo(x + rr * Math.cos(a), y + rr * Math.sin(a)); else c.moveTo(x + rr * Math.cos(a), y + rr * Math.sin(a));
    }
    c.closePath();
  }

  function drawTargets(c, f) {
    const byId = new Map(S.info.targets.map((t) => [t[0], t]));
    const capR = S.info.capture_radius_m;
    c.font = "11px system-ui, sans-serif"; c.textAlign = "left"; c.textBaseline = "bottom";
    for (const [id, state, by] of f.tg) {
      const t = byId.get(id); if (!t) continue;
      const x = X(t[1]), y = Y(t[2]), col = palette[id % palette.length], r = Math.max(7, 1.1 * view.sc);
      if (state === 1 && capR) {
        c.strokeStyle = col; c.globalAlpha = 0.5; c.setLineDash([3, 3]);
        c.beginPath(); c.arc(x, y, capR * view.sc, 0, 2 * Math.PI); c.stroke(); c.setLineDash([]); c.globalAlpha = 1;
      }
      star(c, x, y, r);
      if (state === 0) { c.setLineDash([2, 2]); c.strokeStyle = "#9aa0a6"; c.lineWidth = 1; c.stroke(); c.setLineDash([]); }
      else { c.fillStyle = state === 2 ? "#c9ced3" : col; c.fill(); c.strokeStyle = state === 2 ? col : "#1d2329"; c.lineWidth = 1.2; c.stroke(); }
      c.fillStyle = state === 0 ? "#9aa0a6" : "#1d2329";
      const label = "T" + id + (state === 2 ? " ✓ r" + by : state === 0 ? " (phase " + t[3] + ")" : "");
      c.fillText(label, x + r + 2, y - 2);
    }
  }

  function drawTrails(c, f, groupOf) {
    const L = S.opts.trails; if (L === 0) return;
    const tNow = f.t, tFrom = L < 0 ? -Infinity : tNow - L;
    const paths = new Map();
    for (const [id, h] of S.hist) {
      let lo = 0, hi = h.t.length - 1, end = -1;
      while (lo <= hi) { const mid = (lo + hi) >> 1; if (h.t[mid] <= tNow) { end = mid; lo = mid + 1; } else hi = mid - 1; }
      if (end < 1) continue;
      let start = end;
      if (L < 0) start = 0;
      else { lo = 0; hi = end; while (lo < hi) { const mid = (lo + hi) >> 1; if (h.t[mid] >= tFrom) hi = mid; else lo = mid + 1; } start = lo; }
      if (end - start < 1) continue;
      const col = groupOf.has(id) ? colourOf(groupOf.get(id)) : noGroup;
      let p = paths.get(col); if (!p) { p = new Path2D(); paths.set(col, p); }
      p.moveTo(X(h.x[start]), Y(h.y[start]));
      for (let k = start + 1; k <= end; k++) {
        if (h.t[k] - h.t[k - 1] > 1) p.moveTo(X(h.x[k]), Y(h.y[k])); else p.lineTo(X(h.x[k]), Y(h.y[k]));
      }
    }
    c.lineWidth = 1.3;
    for (const [col, p] of paths) { c.strokeStyle = pale(col); c.stroke(p); }
  }

  function drawLinks(c, f) {
    const R = S.info.comm_radius_m; if (!S.opts.links || R === null) return;
    const R2 = R * R, P = f.p, path = new Path2D();
    for (let i = 0; i < P.length; i++) {
      const a = P[i]; if (a[1] === null) continue;
      for (let j = i + 1; j < P.length; j++) {
        const b = P[j]; if (b[1] === null) continue;
        const dx = a[1] - b[1], dy = a[2] - b[2];
        if (dx * dx + dy * dy <= R2) { path.moveTo(X(a[1]), Y(a[2])); path.lineTo(X(b[1]), Y(b[2])); }
      }
    }
    c.strokeStyle = "#cdd3d9"; c.lineWidth = 1; c.stroke(path);
  }

  function drawSensing(c, f) {
    const r = S.info.sensing_radius_m; if (!S.opts.sensing || r === null) return;
    const paths = new Map(), rr = r * view.sc;
    f.p.forEach((p, i) => {
      if (p[1] === null) return;
      const col = colourOf(f.g[i]);
      let path = paths.get(col); if (!path) { path = new Path2D(); paths.set(col, path); }
      path.moveTo(X(p[1]) + rr, Y(p[2])); path.arc(X(p[1]), Y(p[2]), rr, 0, 2 * Math.PI);
    });
    c.lineWidth = 1;
    for (const [col, path] of paths) { c.strokeStyle = pale(col, 0.3); c.stroke(path); }
  }

  function drawRobots(c, f) {
    const s = Math.max(4.5, 0.75 * view.sc), pilots = new Set(f.pl);
    const bodies = new Map(), outline = new Path2D(), rings = new Path2D();
    f.p.forEach((p, i) => {
      if (p[1] === null) return;
      const x = X(p[1]), y = Y(p[2]), h = p[3] === null ? 0 : p[3];
      const body = new Path2D();
      const ca = Math.cos(h), sa = Math.sin(h), b1 = h + 2.5, b2 = h - 2.5;
      body.moveTo(x + 1.7 * s * ca, y - 1.7 * s * sa);
      body.lineTo(x + s * Math.cos(b1), y - s * Math.sin(b1));
      body.lineTo(x + 0.35 * s * Math.cos(h + Math.PI), y - 0.35 * s * Math.sin(h + Math.PI));
      body.lineTo(x + s * Math.cos(b2), y - s * Math.sin(b2));
      body.closePath();
      const col = colourOf(f.g[i]);
      let all = bodies.get(col); if (!all) { all = new Path2D(); bodies.set(col, all); }
      all.addPath(body); outline.addPath(body);
      if (pilots.has(p[0])) { rings.moveTo(x + 2.3 * s, y); rings.arc(x, y, 2.3 * s, 0, 2 * Math.PI); }
    });
    c.lineWidth = 3; c.strokeStyle = pilotColour; c.stroke(rings);
    c.lineWidth = 1; c.strokeStyle = "#6b5300"; c.stroke(rings);
    for (const [col, path] of bodies) { c.fillStyle = col; c.fill(path); }
    c.lineWidth = 0.9; c.strokeStyle = "#1d2329"; c.stroke(outline);
    // ghosts: dead robots at their last pose
    c.strokeStyle = "#5c6670"; c.lineWidth = 1.6;
    for (const g of f.gh) {
      if (g[1] === null) continue;
      const x = X(g[1]), y = Y(g[2]);
      c.beginPath(); c.moveTo(x - s, y - s); c.lineTo(x + s, y + s); c.moveTo(x - s, y + s); c.lineTo(x + s, y - s); c.stroke();
    }
    if (S.opts.labels) {
      c.font = "10px system-ui, sans-serif"; c.textAlign = "left"; c.textBaseline = "bottom"; c.fillStyle = "#1d2329";
      for (const p of f.p) if (p[1] !== null) c.fillText("r" + p[0] + (pilots.has(p[0]) ? " P" : ""), X(p[1]) + 1.3 * s, Y(p[2]) - 1.1 * s);
      c.fillStyle = "#5c6670";
      for (const g of f.gh) if (g[1] !== null) c.fillText("r" + g[0] + " †", X(g[1]) + s, Y(g[2]) - s);
    }
  }

  function drawOverlay(c, f) {
    const text = `t ${f.s.toFixed(1)} s · tick ${f.t} · epoch ${f.ep} · phase ${f.ph}`;
    c.font = "12px system-ui, sans-serif"; c.textAlign = "left"; c.textBaseline = "top";
    c.fillStyle = "rgba(255,255,255,0.85)"; c.fillRect(8, 8, c.measureText(text).width + 12, 20);
    c.fillStyle = "#1d2329";
    c.fillText(text, 14, 12);
  }

  function draw(now) {
    const t0 = performance.now();
    resize();
    const f = S.frames[S.idx];
    background(f.ph);
    const c = wctx;
    c.setTransform(1, 0, 0, 1, 0, 0);
    c.drawImage(bg, 0, 0);
    c.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    const groupOf = new Map(f.p.map((p, i) => [p[0], f.g[i]]));
    drawTrails(c, f, groupOf);
    drawLinks(c, f);
    drawSensing(c, f);
    drawTargets(c, f);
    drawRobots(c, f);
    drawOverlay(c, f);
    drawTimeline(f);
    panel(f);
    S.drawMs = 0.9 * S.drawMs + 0.1 * (performance.now() - t0);
    publish(f, now);
  }

  // -- drawing: timeline --------------------------------------------------------------------
  const LANES = { capture: 0, phase: 0, epoch: 1, fault: 2, fault_end: 2, death: 2, revive: 2,
                  obstacle_collision: 3, robot_collision: 3 };
  const LANE_NAMES = ["captures", "epochs", "faults", "collisions"];
  const KIND_COLOUR = { capture: "#2ca02c", phase: "#9467bd", epoch: "#1f77b4", fault: "#d62728", fault_end: "#d62728",
                        death: "#1d2329", revive: "#2ca02c", obstacle_collision: "#ff7f0e", robot_collision: "#ff7f0e" };
  let tlMap = { x0: 60, x1: 100, tMin: 0, tMax: 1 };
  const tlX = (t) => tlMap.x0 + ((t - tlMap.tMin) / Math.max(1, tlMap.tMax - tlMap.tMin)) * (tlMap.x1 - tlMap.x0);
  const laneY = (lane) => 20 + lane * 13;

  function timelineBackground() {
    const dpr = window.devicePixelRatio || 1, W = tl.clientWidth, H = tl.clientHeight;
    if (tl.width !== Math.round(W * dpr) || tl.height !== Math.round(H * dpr)) {
      tl.width = Math.round(W * dpr); tl.height = Math.round(H * dpr); S.tlDirty = true;
    }
    if (!S.tlDirty) return;
    S.tlDirty = false;
    tlbg.width = tl.width; tlbg.height = tl.height;
    const c = tlbgctx, n = S.ticks.length;
    c.setTransform(dpr, 0, 0, dpr, 0, 0);
    c.fillStyle = "#ffffff"; c.fillRect(0, 0, W, H);
    tlMap = { x0: 70, x1: W - 10, tMin: n ? S.ticks[0] : 0, tMax: n ? Math.max(S.ticks[n - 1], S.ticks[0] + 1) : 1 };
    c.fillStyle = "#eef1f4"; c.fillRect(tlMap.x0, 13, tlMap.x1 - tlMap.x0, 53);
    c.font = "10px system-ui, sans-serif"; c.textBaseline = "middle"; c.textAlign = "right"; c.fillStyle = "#69737d";
    LANE_NAMES.forEach((name, i) => c.fillText(name, tlMap.x0 - 6, laneY(i)));
    // time axis (mission seconds)
    if (S.info && n) {
      const dt = S.info.dt_s, span = (tlMap.tMax - tlMap.tMin) * dt;
      const step = [1, 2, 5, 10, 20, 30, 60, 120, 300, 600].find((v) => span / v <= 12) || 1200;
      c.textAlign = "center"; c.textBaseline = "top"; c.strokeStyle = "#d7dce1"; c.beginPath();
      for (let s = Math.ceil((tlMap.tMin * dt) / step) * step; s <= tlMap.tMax * dt + 1e-9; s += step) {
        const x = tlX(s / dt); c.moveTo(x, 13); c.lineTo(x, 66); c.fillText(s + " s", x, 1);
      }
      c.stroke();
    }
    // fault intervals: from the fault to its fault_end (or its duration; none for a kill)
    const ends = new Map();
    for (const e of S.events) if (e.kind === "fault_end") ends.set(e.spec || e.fault_kind, e.t);
    c.fillStyle = "rgba(214,39,40,0.18)";
    for (const e of S.events) {
      if (e.kind !== "fault") continue;
      const key = e.spec || e.fault_kind;
      const tEnd = ends.has(key) && ends.get(key) >= e.t ? ends.get(key) : (e.duration_s ? e.t + e.duration_s / S.info.dt_s : null);
      if (tEnd !== null) c.fillRect(tlX(e.t), laneY(2) - 5, Math.max(2, tlX(tEnd) - tlX(e.t)), 10);
    }
    for (const e of S.events) {
      const lane = LANES[e.kind]; if (lane === undefined) continue;
      const x = tlX(e.t), y = laneY(lane);
      c.fillStyle = KIND_COLOUR[e.kind] || "#333"; c.strokeStyle = c.fillStyle;
      if (e.kind === "phase") { c.fillRect(x - 1, 13, 2, 53); continue; }
      if (e.kind === "capture") { c.beginPath(); c.moveTo(x, y - 5); c.lineTo(x + 5, y); c.lineTo(x, y + 5); c.lineTo(x - 5, y); c.closePath(); c.fill(); continue; }
      if (e.kind === "death") { c.lineWidth = 1.6; c.beginPath(); c.moveTo(x - 4, y - 4); c.lineTo(x + 4, y + 4); c.moveTo(x - 4, y + 4); c.lineTo(x + 4, y - 4); c.stroke(); continue; }
      if (e.kind === "fault") { c.fillRect(x - 1.5, y - 5, 3, 10); continue; }
      if (e.kind === "epoch") { c.fillRect(x - 1, y - 4, 2, 8); continue; }
      c.beginPath(); c.arc(x, y, 2.5, 0, 2 * Math.PI); c.fill();
    }
  }

  function drawTimeline(f) {
    timelineBackground();
    const dpr = window.devicePixelRatio || 1;
    tctx.setTransform(1, 0, 0, 1, 0, 0);
    tctx.drawImage(tlbg, 0, 0);
    tctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const x = tlX(f.t);
    tctx.fillStyle = "#d62728"; tctx.fillRect(x - 1, 11, 2, 57);
  }

  function tickAtX(px) {
    const r = (px - tlMap.x0) / Math.max(1, tlMap.x1 - tlMap.x0);
    return Math.round(tlMap.tMin + Math.max(0, Math.min(1, r)) * (tlMap.tMax - tlMap.tMin));
  }

  // -- side panel ---------------------------------------------------------------------------
  function evText(e) {
    const at = `${fmtS(e.s)} (tick ${e.t})`;
    switch (e.kind) {
      case "capture": return `${at}: T${e.target} captured by r${e.robot}`;
      case "phase": return `${at}: phase ${e.phase} begins`;
      case "epoch": return `${at}: epoch ${e.epoch} (first claimed by r${e.robot})`;
      case "fault": return `${at}: fault ${e.spec || e.fault_kind}` + (e.robots && e.robots.length ? ` hits r${[].concat(e.robots).join(", r")}` : "");
      case "fault_end": return `${at}: fault ${e.spec || e.fault_kind} ends`;
      case "death": return `${at}: r${e.robot} dies` + (e.why ? ` (${e.why})` : "");
      case "revive": return `${at}: r${e.robot} is back` + (e.why ? ` (${e.why})` : "");
      case "obstacle_collision": return `${at}: r${e.robot} blocked by an obstacle`;
      case "robot_collision": return `${at}: r${(e.robots || []).join(" and r")} touch`;
      default: return `${at}: ${e.kind}`;
    }
  }

  function panel(f) {
    const n = S.frames.length;
    $("tick").textContent = String(f.t);
    $("tick-of").textContent = n ? ` / ${S.ticks[n - 1]}` : "";
    $("time").textContent = fmtS(f.s) + (S.end ? " / " + fmtS(S.end.s) : "");
    $("epoch").textContent = String(f.ep); $("phase").textContent = String(f.ph);
    $("readout").textContent = `tick ${f.t} · ${fmtS(f.s)}` + (S.follow ? " · following live" : "");
    $("play").classList.toggle("playing", S.playing || S.follow);
    $("fps").textContent = S.playing && S.fps > 0 ? `${S.fps.toFixed(0)} fps · ${S.drawMs.toFixed(1)} ms/frame` : "";
    const key = `${S.idx}:${n}:${S.events.length}`;
    if (key === S.panelKey) return;
    S.panelKey = key;
    const groups = new Map(), pilots = new Set(f.pl);
    f.p.forEach((p, i) => { const g = f.g[i]; if (!groups.has(g)) groups.set(g, []); groups.get(g).push(p[0]); });
    const rows = [...groups.keys()].sort((a, b) => a - b).map((g) => {
      const ids = groups.get(g), pil = ids.filter((r) => pilots.has(r));
      const name = g < 0 ? "no group" : "group " + g;
      return [colourOf(g), `${name}: ${ids.length} robot${ids.length === 1 ? "" : "s"}` + (pil.length ? `, pilot r${pil.join(", r")}` : ""), false];
    });
    if (f.gh.length) rows.push([null, `dead: r${f.gh.map((g) => g[0]).join(", r")}`, true]);
    setRows("groups", rows);
    const byId = new Map(S.info.targets.map((t) => [t[0], t]));
    setRows("targets", f.tg.map(([id, st, by, at]) => {
      const t = byId.get(id) || [id, 0, 0, 0];
      const what = st === 2 ? `captured by r${by} at ${fmtS(at * S.info.dt_s)}` : st === 1 ? "pending" : `hidden (phase ${t[3]})`;
      return [palette[id % palette.length], `T${id} (${t[1]}, ${t[2]}): ${what}`, st === 0];
    }));
    let hi = S.events.length - 1;
    while (hi >= 0 && S.events[hi].t > f.t) hi--;
    const recent = S.events.slice(Math.max(0, hi - 7), hi + 1).reverse();
    setRows("events", recent.length ? recent.map((e) => [KIND_COLOUR[e.kind] || null, evText(e), false]) : [[null, "none yet", true]]);
  }
  /* rows: [[colour or null, text, dim]]; built with the DOM (the page's CSP allows no inline styles) */
  function setRows(id, rows) {
    const el = $(id), key = JSON.stringify(rows);
    if (el.dataset.key === key) return;
    el.dataset.key = key;
    el.replaceChildren(...rows.map(([col, text, dim]) => {
      const row = document.createElement("div");
      row.className = dim ? "row dim" : "row";
      if (col) { const sw = document.createElement("span"); sw.className = "sw"; sw.style.background = col; row.appendChild(sw); }
      row.appendChild(document.createTextNode(text));
      return row;
    }));
  }

  function updateBadge() {
    const b = $("badge");
    if (S.live && !S.end) { b.textContent = "live"; b.className = "badge live"; }
    else { b.textContent = "replay"; b.className = "badge replay"; }
    let st = S.status;
    if (S.end) st = `ended: ${S.end.reason}` + (S.end.s !== undefined ? ` at ${fmtS(S.end.s)}` : "");
    if (S.runId) st += ` · run ${S.runId}`;
    $("status").textContent = st;
  }

  // -- state for tests and tools ------------------------------------------------------------
  function publish(f, now) {
    S.draws++;
    const stamps = S.drawStamps;
    stamps.push(now);
    while (stamps.length && now - stamps[0] > 1000) stamps.shift();
    if (stamps.length >= 3 && now - stamps[0] >= 250) S.fps = ((stamps.length - 1) * 1000) / (now - stamps[0]);
    if (f && S.follow && f.t !== S.lastFollowed) { S.followed++; S.lastFollowed = f.t; }
    const n = S.frames.length;
    window.shoal = {
      tick: f ? f.t : null, time_s: f ? f.s : null, poses: f ? f.p : [],
      groups: f ? f.p.map((p, i) => [p[0], f.g[i]]) : [], pilots: f ? f.pl : [],
      epoch: f ? f.ep : null, phase: f ? f.ph : null,
      targets: f ? f.tg.map(([id, st, by, at]) => [id, STATES[st], by, at]) : [], ghosts: f ? f.gh : [],
      playing: S.playing || S.follow, following: S.follow, speed: S.speed, fps: S.fps, draw_ms: S.drawMs,
      live: S.live, ended: !!S.end, end: S.end, first_tick: n ? S.ticks[0] : null, last_tick: n ? S.ticks[n - 1] : null,
      frames: n, index: S.idx, live_frames: S.liveFrames, followed_ticks: S.followed, draws: S.draws,
      status: $("status").textContent, run_id: S.runId, events: S.events.length,
      scenario: S.info ? S.info.scenario : null, robots: S.info ? S.info.robots.length : null,
    };
  }

  // -- controls -----------------------------------------------------------------------------
  function syncOptionInputs() {
    $("trails").value = String(S.opts.trails);
    if ($("trails").value !== String(S.opts.trails)) {  // a value the select has no option for
      const o = document.createElement("option"); o.value = String(S.opts.trails); o.textContent = S.opts.trails + " ticks";
      $("trails").appendChild(o); $("trails").value = String(S.opts.trails);
    }
    $("links").checked = S.opts.links; $("sensing").checked = S.opts.sensing; $("labels").checked = S.opts.labels;
    $("speed").value = String(S.speed);
  }
  function wire() {
    $("play").onclick = togglePlay;
    $("step-back").onclick = () => seekIndex(S.idx - 1);
    $("step-fwd").onclick = () => seekIndex(S.idx + 1);
    $("to-start").onclick = () => seekIndex(0);
    $("to-end").onclick = toEnd;
    $("speed").onchange = (e) => { S.speed = Number(e.target.value) || 1; S.dirty = true; };
    $("trails").onchange = (e) => { S.opts.trails = Number(e.target.value); S.dirty = true; };
    for (const id of ["links", "sensing", "labels"]) $(id).onchange = (e) => { S.opts[id] = e.target.checked; S.dirty = true; };
    let dragging = false;
    const seekAt = (ev) => { const r = tl.getBoundingClientRect(); seekIndex(indexOfTick(tickAtX(ev.clientX - r.left))); };
    tl.addEventListener("mousedown", (ev) => { dragging = true; seekAt(ev); });
    window.addEventListener("mouseup", () => { dragging = false; });
    tl.addEventListener("mousemove", (ev) => {
      const r = tl.getBoundingClientRect(), px = ev.clientX - r.left;
      if (dragging) seekAt(ev);
      let best = null, bd = 6;
      for (const e of S.events) { const d = Math.abs(tlX(e.t) - px); if (d < bd) { bd = d; best = e; } }
      const t = tickAtX(px);
      $("tip").textContent = best ? evText(best) : (S.info && S.frames.length ? `tick ${t} · ${fmtS(t * S.info.dt_s)}` : "");
    });
    window.addEventListener("keydown", (ev) => {
      if (ev.target && ev.target.tagName === "SELECT") return;
      const k = ev.key, by = ev.shiftKey ? 10 : 1;
      if (k === " ") { togglePlay(); ev.preventDefault(); }
      else if (k === "ArrowLeft") seekIndex(S.idx - by);
      else if (k === "ArrowRight") seekIndex(S.idx + by);
      else if (k === "Home") seekIndex(0);
      else if (k === "End") toEnd();
    });
    window.addEventListener("resize", () => { S.dirty = true; S.tlDirty = true; });
  }

  function readQuery() {
    if (query.has("speed")) S.speed = Math.max(0.01, Number(query.get("speed")) || 1);
    if (query.has("trails")) S.opts.trails = Math.round(Number(query.get("trails")) || 0);
    if (query.has("links")) S.opts.links = query.get("links") === "1";
    if (query.has("sensing")) S.opts.sensing = query.get("sensing") === "1";
    if (query.has("labels")) S.opts.labels = query.get("labels") === "1";
  }

  async function boot() {
    wire();
    readQuery();
    syncOptionInputs();
    let m;
    try {
      const r = await fetch("run.json", { cache: "no-store" });
      if (!r.ok) throw new Error("HTTP " + r.status);
      m = await r.json();
    } catch (e) {
      S.status = "cannot load the run: " + e.message; updateBadge(); S.dirty = true; requestAnimationFrame(loop); return;
    }
    S.live = !!m.live;
    apply(m, false);
    const paused = query.get("paused") === "1";
    if (query.has("tick")) {
      S.idx = indexOfTick(Number(query.get("tick")));
      S.playing = !paused;
    } else if (liveRunning()) {
      S.follow = !paused; S.idx = Math.max(0, S.frames.length - 1);
    } else {
      S.idx = 0; S.playing = !paused;
    }
    if (liveRunning()) openStream();
    updateBadge();
    S.dirty = true;
    requestAnimationFrame(loop);
  }
  boot();
})();
