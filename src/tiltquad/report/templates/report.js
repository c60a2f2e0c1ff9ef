/* tiltquad report: inflates plotly.js and the figures, draws them and drives the 3D viewers. No network. */
(function () {
  "use strict";
  var TEMPLATE = JSON.parse(document.getElementById("tq-plotly-template").textContent);
  var CONFIG = { responsive: true, displaylogo: false, toImageButtonOptions: { format: "svg" } };
  var FIGURES = null;
  var SIZES = { f8: 8, f4: 4, i4: 4, u4: 4, i2: 2, u2: 2, i1: 1, u1: 1 };
  var TYPES = { f8: Float64Array, f4: Float32Array, i4: Int32Array, u4: Uint32Array, i2: Int16Array,
                u2: Uint16Array, i1: Int8Array, u1: Uint8Array };

  // Base64 text of an octet-stream script, raw-deflated (see tiltquad/report/_pack.py) -> bytes.
  function inflate(id) {
    var text = document.getElementById(id).textContent.replace(/\s+/g, "");
    var bytes;
    if (Uint8Array.fromBase64) bytes = Uint8Array.fromBase64(text);
    else {
      var bin = atob(text);
      bytes = new Uint8Array(bin.length);
      for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    }
    var stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate-raw"));
    return new Response(stream).arrayBuffer();
  }

  // plotly.js runs as an inline script allowed by its SHA-256 in the page's policy: the browser
  // itself checks that what was inflated is exactly the bundle that was hashed.
  function loadPlotly() {
    return inflate("tq-plotly-js").then(function (buf) {
      var s = document.createElement("script");
      s.textContent = new TextDecoder().decode(buf);
      document.head.appendChild(s);
      s.remove();
      if (!window.Plotly) throw new Error("plotly.js did not load");
    });
  }

  // u32 LE json length | json | padding to 8 | byte-shuffled arrays; {"$b": [offset, count,
  // dtype, base count]} in the json stands for an array (a prefix when count < base count).
  function loadFigures() {
    return inflate("tq-figures").then(function (buf) {
      var n = new DataView(buf).getUint32(0, true);
      var start = 4 + n + ((8 - (4 + n) % 8) % 8);
      var bin = new Uint8Array(buf, start);
      var json = new TextDecoder().decode(new Uint8Array(buf, 4, n));
      FIGURES = JSON.parse(json, function (key, v) {
        if (v && typeof v === "object" && !Array.isArray(v) && v.$b) {
          var off = v.$b[0], count = v.$b[1], size = SIZES[v.$b[2]], base = v.$b[3];
          var out = new Uint8Array(count * size);
          for (var k = 0; k < size; k++) {
            var p = off + k * base;
            for (var i = 0; i < count; i++) out[i * size + k] = bin[p + i];
          }
          return new TYPES[v.$b[2]](out.buffer);
        }
        return v;
      });
    });
  }

  function figure(id) {
    var f = FIGURES[parseInt(id.slice(3), 10)];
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
  var loaded = Promise.all([loadPlotly(), loadFigures()]);
  function render(el) {
    if (!el._tqDrawn) {
      el._tqDrawn = loaded.then(function () {
        return el.classList.contains("tq-viewer") ? setupViewer(el) : drawPlot(el);
      }).then(function () { el.dataset.drawn = "true"; }, function (err) {
        el.dataset.drawn = "error";
        console.error("tiltquad report: figure " + (el.id || "") + " failed to draw:", err);
      });
    }
    return el._tqDrawn;
  }
  function renderAll() { return Promise.all(items.map(render)); }
  window.tiltquadReport = { renderAll: renderAll, loaded: loaded };
  var visible = [];
  function near(el) {
    var r = el.getBoundingClientRect();
    return r.bottom > -600 && r.top < window.innerHeight + 600;
  }
  var queue = [];
  function next() {
    var el = queue.shift();
    if (!el) {
      renderAll().then(function () {
        document.body.dataset.readyMs = String(Math.round(performance.now()));
        document.body.dataset.ready = "true";
      });
      return;
    }
    render(el).then(function () { setTimeout(next, 0); });
  }
  function start() {
    // Interactive once plotly is loaded and the figures in view are drawn; the rest follow.
    visible = items.filter(near);
    Promise.all([loaded].concat(visible.map(render))).then(function () {
      document.body.dataset.interactiveMs = String(Math.round(performance.now()));
      document.body.dataset.interactive = "true";
      queue = items.filter(function (el) { return visible.indexOf(el) < 0; });
      setTimeout(next, 0);
    });
    if ("IntersectionObserver" in window) {
      var io = new IntersectionObserver(function (entries) {
        entries.forEach(function (e) { if (e.isIntersecting) { io.unobserve(e.target); render(e.target); } });
      }, { rootMargin: "600px 0px" });
      items.forEach(function (el) { io.observe(el); });
    }
  }
  loaded.then(null, function (err) {
    document.body.dataset.ready = "error";
    console.error("tiltquad report: could not load plotly.js or the figures:", err);
  });
  window.addEventListener("beforeprint", renderAll);
  if (document.readyState === "complete") setTimeout(start, 0);
  else window.addEventListener("load", function () { setTimeout(start, 0); });
})();
