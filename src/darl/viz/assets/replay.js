
(function () {
  "use strict";
  const gd = document.getElementById("darl-episode");
  const slider = document.getElementById("slider");
  const playBtn = document.getElementById("play");
  const speedSel = document.getElementById("speed");
  const label = document.getElementById("step-label");
  const info = document.getElementById("info");
  const errBox = document.getElementById("darl-errors");
  const D = DARL, K = D.num_adversaries, M = D.bins, F = D.frames.length;
  const T = { evTrail: 0, advTrail: 1, ev: K + 1, adv: K + 2, goal: K + 3,
              danger: K + 4, sense: K + 5, heat: K + 8 };
  const N_CIRCLE = 36;
  let frame = 0, playing = false, timer = null, drawing = false, pending = null;

  function circles(c, r, xs, ys, zs) {
    // three great circles (xy, xz, yz planes) of radius r (m) around c, separated by nulls
    for (let plane = 0; plane < 3; plane++) {
      for (let i = 0; i <= N_CIRCLE; i++) {
        const a = 2 * Math.PI * i / N_CIRCLE, u = r * Math.cos(a), v = r * Math.sin(a);
        const p = plane === 0 ? [u, v, 0] : plane === 1 ? [u, 0, v] : [0, u, v];
        xs.push(c[0] + p[0]); ys.push(c[1] + p[1]); zs.push(c[2] + p[2]);
      }
      xs.push(null); ys.push(null); zs.push(null);
    }
  }
  function trail(pts, t) {
    const x = [], y = [], z = [];
    for (let i = 0; i <= t; i++) { x.push(pts[i][0]); y.push(pts[i][1]); z.push(pts[i][2]); }
    return [x, y, z];
  }
  function dist(a, b) { return Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]); }
  function heat(f) {
    const z = [];
    for (let e = 0; e < M; e++) z.push(new Array(M).fill(0));
    const h = D.hist[f];
    for (let j = 0; j < h[0].length; j++) {
      const idx = h[0][j], a = Math.floor(idx / M), e = idx % M;  // index = azimuth * m + elevation
      z[e][a] = h[1][j];
    }
    return z;
  }
  function setTrace(i, x, y, z) { gd.data[i].x = x; gd.data[i].y = y; gd.data[i].z = z; }

  function update(f) {
    const t = D.frames[f], ev = D.evader[t];
    let xyz = trail(D.evader, t);
    setTrace(T.evTrail, xyz[0], xyz[1], xyz[2]);
    const ax = [], ay = [], az = [], colors = [], dx = [], dy = [], dz = [];
    let nearest = Infinity;
    for (let k = 0; k < K; k++) {
      const pts = D.adversaries.map(function (s) { return s[k]; });
      xyz = trail(pts, t);
      setTrace(T.evTrail + 1 + k, xyz[0], xyz[1], xyz[2]);
      const p = pts[t], on = D.active[t][k];
      ax.push(p[0]); ay.push(p[1]); az.push(p[2]);
      colors.push(on ? D.colors[k % D.colors.length] : "#bbbbbb");
      if (on) {
        circles(p, D.danger_radius, dx, dy, dz);
        nearest = Math.min(nearest, dist(ev, p) - D.body_radius);
      }
    }
    setTrace(T.ev, [ev[0]], [ev[1]], [ev[2]]);
    setTrace(T.adv, ax, ay, az);
    gd.data[T.adv].marker.color = colors;
    const g = D.goal[t];
    setTrace(T.goal, [g[0]], [g[1]], [g[2]]);
    setTrace(T.danger, dx, dy, dz);
    const sx = [], sy = [], sz = [];
    circles(ev, D.sensor_range, sx, sy, sz);
    setTrace(T.sense, sx, sy, sz);
    gd.data[T.heat].z = heat(f);
    gd.layout.datarevision = f;

    const returning = dist(g, D.evader[0]) < 1e-6 && t > 0;
    let text = "t = " + (t * D.dt).toFixed(0) + " s (" + (t * D.dt / 60).toFixed(1) + " min)"
      + " · distance to current goal " + dist(ev, g).toFixed(1) + " m"
      + " · nearest adversary surface " + (isFinite(nearest) ? nearest.toFixed(1) + " m" : "none")
      + " · " + (returning ? "returning to the start" : "heading to the goal");
    if (f === F - 1) text += " · END: " + D.result + " (" + D.cause + ")";
    info.textContent = text;
    label.textContent = "step " + t + " / " + D.length + "  (frame " + (f + 1) + "/" + F + ")";
  }

  function draw(f) {
    frame = Math.max(0, Math.min(F - 1, f));
    slider.value = String(frame);
    if (drawing) { pending = frame; return Promise.resolve(); }
    drawing = true;
    update(frame);
    return Plotly.react(gd, gd.data, gd.layout).then(function () {
      drawing = false;
      document.body.dataset.frame = String(frame);
      document.body.dataset.ready = "1";
      errBox.textContent = window.__darlErrors.join("\n");
      if (pending !== null) { const p = pending; pending = null; return draw(p); }
    });
  }
  function stop() {
    playing = false; clearTimeout(timer);
    playBtn.innerHTML = "&#9654; Play";
  }
  function tick() {
    if (!playing) return;
    if (frame >= F - 1) { stop(); return; }
    const started = performance.now();
    draw(frame + 1).then(function () {
      const wait = 1000 / (D.fps * Number(speedSel.value)) - (performance.now() - started);
      timer = setTimeout(tick, Math.max(0, wait));
    });
  }
  function play() {
    if (frame >= F - 1) frame = 0;
    playing = true;
    playBtn.innerHTML = "&#10074;&#10074; Pause";
    draw(frame).then(function () { timer = setTimeout(tick, 1000 / (D.fps * Number(speedSel.value))); });
  }
  playBtn.addEventListener("click", function () { if (playing) stop(); else play(); });
  slider.addEventListener("input", function () { stop(); draw(Number(slider.value)); });
  document.addEventListener("keydown", function (e) {
    if (e.target && e.target.tagName === "SELECT") return;
    if (e.key === " ") { e.preventDefault(); if (playing) stop(); else play(); }
    else if (e.key === "ArrowRight") { stop(); draw(frame + 1); }
    else if (e.key === "ArrowLeft") { stop(); draw(frame - 1); }
  });

  slider.max = String(F - 1);
  const hash = window.location.hash || "";
  const m = /frame=(\d+)/.exec(hash), sp = /speed=([0-9.]+)/.exec(hash);
  if (sp && Array.prototype.some.call(speedSel.options, function (o) { return o.value === sp[1]; }))
    speedSel.value = sp[1];
  draw(m ? Number(m[1]) : 0).then(function () { if (/play/.test(hash)) play(); });
})();
