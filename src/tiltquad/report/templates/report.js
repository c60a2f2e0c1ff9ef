/* tiltquad report: draws the embedded plotly figures and drives the 3D viewers. No network. */
(function () {
  "use strict";
  var TEMPLATE = JSON.parse(document.getElementById("tq-plotly-template").textContent);
  var CONFIG = { responsive: true, displaylogo: false, toImageButtonOptions: { format: "svg" } };

  function figure(id) {
    var f = JSON.parse(document.getElementById(id + "-data").textContent);
    f.layout = f.layout || {};
    f.layout.template = TEMPLATE;
    return f;
  }

  function lastAtOrBefore(times, t) {
    var lo = 0, hi = times.length - 1;
    if (t <= times[0]) return 0;
    if (t >= times[hi]) return hi;
    while (hi - lo > 1) {
      var mid = (lo + hi) >> 1;
      if (times[mid] <= t) lo = mid; else hi = mid;
    }
    return lo;
  }

  function setupViewer(root) {
    var gd = root.querySelector(".tq-viewer-plot");
    var f = figure(gd.dataset.fig);
    var times = f.times;
    var last = times.length - 1;
    var play = root.querySelector(".tq-play");
    var slider = root.querySelector(".tq-slider");
    var out = root.querySelector(".tq-time");
    var speedSel = root.querySelector(".tq-speed");
    var readout = root.querySelector(".tq-readout");
    var info = f.info || [];
    var speed = parseFloat(speedSel.value) || 1;
    var shown = 0, requested = 0, busy = false, playing = false, raf = 0, simStart = 0, wallStart = 0;

    function label(i) { return "t = " + times[i].toFixed(2) + " s"; }

    function draw() {
      busy = true;
      var i = requested;
      Plotly.animate(gd, [String(i)], {
        frame: { duration: 0, redraw: true }, transition: { duration: 0 }, mode: "immediate"
      }).then(done, done);
      function done() {
        busy = false;
        shown = i;
        root.dataset.drawnFrame = String(i);
        if (requested !== i) draw();
      }
    }

    function show(i) {
      requested = i;
      slider.value = String(i);
      out.value = label(i);
      out.textContent = label(i);
      root.dataset.frame = String(i);
      root.dataset.time = String(times[i]);
      if (readout) readout.textContent = info[i] || "";
      if (!busy) draw();
    }

    function tick(now) {
      if (!playing) return;
      var t = simStart + (now - wallStart) / 1000 * speed;
      if (t >= times[last]) { show(last); stop(); return; }
      var i = lastAtOrBefore(times, t);
      if (i !== requested) show(i);
      raf = requestAnimationFrame(tick);
    }

    function start() {
      if (requested >= last) show(0);
      playing = true;
      simStart = times[requested];
      wallStart = performance.now();
      play.textContent = "\u275A\u275A Pause";
      play.setAttribute("aria-pressed", "true");
      root.dataset.playing = "true";
      raf = requestAnimationFrame(tick);
    }

    function stop() {
      playing = false;
      cancelAnimationFrame(raf);
      play.textContent = "\u25B6 Play";
      play.setAttribute("aria-pressed", "false");
      root.dataset.playing = "false";
    }

    function restartClock() { simStart = times[requested]; wallStart = performance.now(); }

    play.addEventListener("click", function () { if (playing) stop(); else start(); });
    slider.addEventListener("input", function () {
      show(parseInt(slider.value, 10));
      if (playing) restartClock();
    });
    speedSel.addEventListener("change", function () {
      speed = parseFloat(speedSel.value) || 1;
      if (playing) restartClock();
    });
    root.addEventListener("keydown", function (e) {
      if (e.target === slider || e.target === speedSel) return;
      if (e.key === " ") { e.preventDefault(); if (playing) stop(); else start(); }
    });
    slider.max = String(last);
    out.textContent = label(0);
    if (readout) readout.textContent = info[0] || "";
    root.dataset.frame = "0";
    root.dataset.time = String(times[0]);
    root.dataset.playing = "false";
    return Plotly.newPlot(gd, { data: f.data, layout: f.layout, frames: f.frames, config: CONFIG });
  }

  function drawPlot(div) {
    var f = figure(div.dataset.fig);
    return Plotly.newPlot(div, f.data, f.layout, CONFIG);
  }

  // Figures are drawn when they come near the viewport, and the rest one at a time in the
  // background, so the page is readable at once however many flights it holds.
  var items = Array.prototype.slice.call(document.querySelectorAll(".tq-plot, .tq-viewer"));
  function render(el) {
    if (!el._tqDrawn) {
      el._tqDrawn = Promise.resolve().then(function () {
        return el.classList.contains("tq-viewer") ? setupViewer(el) : drawPlot(el);
      }).then(function () { el.dataset.drawn = "true"; }, function (err) {
        el.dataset.drawn = "error";
        console.error("tiltquad report: figure " + (el.id || "") + " failed to draw:", err);
      });
    }
    return el._tqDrawn;
  }
  function renderAll() { return Promise.all(items.map(render)); }
  window.tiltquadReport = { renderAll: renderAll };
  if ("IntersectionObserver" in window) {
    var io = new IntersectionObserver(function (entries) {
      entries.forEach(function (e) { if (e.isIntersecting) { io.unobserve(e.target); render(e.target); } });
    }, { rootMargin: "600px 0px" });
    items.forEach(function (el) { io.observe(el); });
  }
  var queue = items.slice();
  function next() {
    var el = queue.shift();
    if (!el) { renderAll().then(function () { document.body.dataset.ready = "true"; }); return; }
    render(el).then(function () { setTimeout(next, 0); });
  }
  window.addEventListener("beforeprint", renderAll);
  if (document.readyState === "complete") setTimeout(next, 0);
  else window.addEventListener("load", function () { setTimeout(next, 0); });
})();
