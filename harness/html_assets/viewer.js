/* cmis-bench results page: image viewer (vanilla JS, no dependencies, works from file://).
 *
 * Each scene's data script calls CMIS.addScene({id, width, height, reference, images}); an image's
 * `data` is base64(zlib(low bytes | high bytes)) of H*W*3 half floats (harness/html_report.py,
 * encode_half). CMIS.start() builds one Viewer per <div class="viewer" data-scene="...">, decodes
 * the images with the browser's DecompressionStream, and sets <body data-ready="1"> when done.
 */
(function () {
  "use strict";
  const CMIS = (window.CMIS = { scenes: {}, viewers: [], active: null, ready: false });
  CMIS.addScene = function (d) { CMIS.scenes[d.id] = d; };

  const LUM = [0.21268, 0.7152, 0.0722]; // the authors' luminance weights (paper notes §3.5)
  const RELMSE_EPS = 0.01;
  const METRICS = {
    smape: { label: "SMAPE |r−e| / (|r|+|e|)", lo: -3, hi: 0 },
    relsq: { label: "relative squared (e−r)² / (r²+0.01)", lo: -4, hi: 2 },
  };

  // ----- Half floats -----
  const HALF = new Float32Array(65536);
  for (let h = 0; h < 65536; h++) {
    const sign = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, m = h & 0x3ff;
    HALF[h] = sign * (e === 0 ? m * 2 ** -24 : e === 31 ? (m ? NaN : Infinity)
                                              : (1 + m / 1024) * 2 ** (e - 15));
  }

  async function decodeImage(b64, n) {
    const bin = atob(b64), bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    if (typeof DecompressionStream === "undefined")
      throw new Error("this browser lacks DecompressionStream (needed to read the images)");
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
    const u8 = new Uint8Array(await new Response(stream).arrayBuffer());
    if (u8.length !== 2 * n) throw new Error(`image data has ${u8.length / 2} values, expected ${n}`);
    const out = new Float32Array(n);
    for (let i = 0; i < n; i++) out[i] = HALF[u8[i] | (u8[n + i] << 8)];
    return out;
  }

  // ----- Tone mapping: linear × 2^EV, clip, sRGB transfer curve -----
  function srgb8(x) {
    if (!(x > 0)) return 0;
    if (x >= 1) return 255;
    const v = x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055;
    return Math.round(v * 255);
  }

  function fmt(v, digits) {
    if (v === null || v === undefined || !isFinite(v)) return "–";
    if (v !== 0 && (Math.abs(v) < 1e-3 || Math.abs(v) >= 1e4)) return v.toExponential(2);
    return v.toFixed(digits === undefined ? 4 : digits);
  }

  function el(tag, attrs, ...kids) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") e.className = v; else if (k === "text") e.textContent = v;
      else e.setAttribute(k, v);
    }
    for (const k of kids) if (k !== null && k !== undefined) e.append(k);
    return e;
  }

  function percentile(values, q) {
    const a = Float32Array.from(values).sort();
    return a.length ? a[Math.min(a.length - 1, Math.floor(q * a.length))] : 0;
  }

  function hexToRgb(h) { return [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16)); }

  // ----- One scene's viewer -----
  class Viewer {
    constructor(root, scene, config) {
      this.root = root; this.scene = scene;
      this.W = scene.width; this.H = scene.height; this.n = this.W * this.H * 3;
      this.cmap = (config.colormap || []).map(hexToRgb);
      if (this.cmap.length < 2) this.cmap = [[0, 0, 0], [255, 255, 255]];
      this.methods = []; this.budgets = []; this.byKey = {};
      for (const im of scene.images) {
        if (!this.methods.includes(im.method)) this.methods.push(im.method);
        if (!this.budgets.includes(im.budget)) this.budgets.push(im.budget);
        this.byKey[im.method + "|" + im.budget] = im;
      }
      const last = scene.images[scene.images.length - 1];
      this.state = { method: last.method, budget: last.budget, hold: false, pinned: false, ev: 0,
                     metric: "smape", errAuto: {}, errUser: {}, zoom: 1, tx: 0, ty: 0 };
      this.build();
    }

    async load() {
      const s = this.scene;
      s.reference.pixels = await decodeImage(s.reference.data, this.n);
      await Promise.all(s.images.map(async (im) => { im.pixels = await decodeImage(im.data, this.n); }));
      this.lumRef = this.luminance(s.reference.pixels);
      // One heat-map scale per budget (the largest 99th percentile of its methods), so the
      // maps of the methods compared at a budget share a colour bar; the slider overrides it.
      for (const m of Object.keys(METRICS)) {
        const auto = (this.state.errAuto[m] = {});
        for (const im of s.images) {
          const p99 = Math.max(percentile(this.errorMap(im, m), 0.99), 10 ** METRICS[m].lo);
          auto[im.budget] = Math.max(auto[im.budget] || 0, p99);
        }
      }
      this.root.querySelector(".loading").remove();
      this.update();
      this.applyView();
    }

    luminance(px) {
      const L = new Float64Array(this.W * this.H);
      for (let i = 0; i < L.length; i++)
        L[i] = LUM[0] * px[3 * i] + LUM[1] * px[3 * i + 1] + LUM[2] * px[3 * i + 2];
      return L;
    }

    errorMap(im, metric) {
      const cacheKey = "_err_" + metric;
      if (im[cacheKey]) return im[cacheKey];
      const e = this.luminance(im.pixels), r = this.lumRef, out = new Float32Array(e.length);
      for (let i = 0; i < e.length; i++) {
        if (metric === "smape") {
          const den = Math.abs(r[i]) + Math.abs(e[i]);
          out[i] = den > 0 ? Math.abs(r[i] - e[i]) / den : 0;
        } else {
          out[i] = (e[i] - r[i]) ** 2 / (r[i] * r[i] + RELMSE_EPS);
        }
      }
      return (im[cacheKey] = out);
    }

    // ----- DOM -----
    build() {
      const r = this.root;
      r.textContent = "";
      r.tabIndex = 0;
      this.sel = { method: el("select", { class: "method", "aria-label": "method" }),
                   budget: el("select", { class: "budget", "aria-label": "budget" }),
                   metric: el("select", { class: "errmetric", "aria-label": "error map" }) };
      for (const m of this.methods) {
        const biased = this.scene.images.find((im) => im.method === m).biased;
        this.sel.method.append(el("option", { value: m, text: biased ? m + " (biased)" : m }));
      }
      for (const b of this.budgets) this.sel.budget.append(el("option", { value: b, text: b }));
      for (const [k, v] of Object.entries(METRICS)) this.sel.metric.append(el("option", { value: k, text: v.label }));
      this.flipBtn = el("button", { class: "flip", type: "button", "aria-pressed": "false",
                                    title: "hold R to flip, T to toggle", text: "Reference (T)" });
      this.exposure = el("input", { class: "exposure", type: "range", min: "-10", max: "10",
                                    step: "0.25", value: "0", "aria-label": "exposure (EV)" });
      this.evOut = el("output", { class: "ev", text: "+0.00 EV" });
      const reset = el("button", { class: "reset", type: "button", text: "Reset view (0)" });
      r.append(el("div", { class: "controls" },
        el("label", {}, "Method ", this.sel.method), el("label", {}, "Budget ", this.sel.budget),
        this.flipBtn, el("label", {}, "Exposure ", this.exposure, this.evOut), reset));

      this.canvas = el("canvas", { class: "pane-image", width: this.W, height: this.H });
      this.errCanvas = el("canvas", { class: "pane-error", width: this.W, height: this.H });
      // Small canvases, read back by the pixel tests: keep them in memory (no readback warning).
      this.ctx = this.canvas.getContext("2d", { willReadFrequently: true });
      this.ectx = this.errCanvas.getContext("2d", { willReadFrequently: true });
      this.imgTitle = el("div", { class: "pane-title" });
      this.frames = [el("div", { class: "frame" }, this.canvas), el("div", { class: "frame" }, this.errCanvas)];
      this.cbar = el("canvas", { class: "cbar", width: 256, height: 1 });
      this.ticks = el("div", { class: "ticks" });
      this.errMaxIn = el("input", { class: "errmax", type: "range", step: "0.05",
                                    "aria-label": "heat map maximum (log10)" });
      const cbarBox = el("div", { class: "colorbar" }, this.cbar, this.ticks,
        el("label", { class: "small" }, "scale max ", this.errMaxIn));
      this.statBox = el("div", { class: "stats" });
      this.methodTable = el("table", { class: "methods" });
      this.pixel = el("div", { class: "pixel dim", text: "hover a pane for pixel values" });
      r.append(el("div", { class: "panes" },
        el("div", { class: "pane" }, this.imgTitle, this.frames[0]),
        el("div", { class: "pane" }, el("div", { class: "pane-title" }, "Error: ", this.sel.metric),
           this.frames[1], cbarBox),
        el("div", { class: "side" }, this.statBox, this.methodTable, this.pixel)),
        el("p", { class: "loading dim", text: "Decoding images…" }));
      for (const f of this.frames) f.style.aspectRatio = `${this.W} / ${this.H}`;

      // ----- Events -----
      this.sel.method.addEventListener("change", () => this.select(this.sel.method.value, null));
      this.sel.budget.addEventListener("change", () => this.select(null, this.sel.budget.value));
      this.sel.metric.addEventListener("change", () => { this.state.metric = this.sel.metric.value; this.update(); });
      this.flipBtn.addEventListener("click", () => this.setPinned(!this.state.pinned));
      this.exposure.addEventListener("input", () => this.setExposure(parseFloat(this.exposure.value)));
      this.errMaxIn.addEventListener("input", () => {
        this.state.errUser[this.state.metric] = 10 ** parseFloat(this.errMaxIn.value); this.update();
      });
      reset.addEventListener("click", () => this.resetView());
      this.cbar.title = "double-click: automatic scale";
      this.cbar.addEventListener("dblclick", () => { this.state.errUser[this.state.metric] = null; this.update(); });
      const activate = () => {
        if (CMIS.active === this) return;
        if (CMIS.active) CMIS.active.root.classList.remove("active");
        CMIS.active = this;
        r.classList.add("active");
      };
      r.addEventListener("pointerenter", activate);
      r.addEventListener("focusin", activate);
      for (const f of this.frames) this.bindZoomPan(f);
    }

    bindZoomPan(frame) {
      frame.addEventListener("wheel", (ev) => {
        ev.preventDefault();
        const rect = frame.getBoundingClientRect();
        this.zoomAt(ev.clientX - rect.left, ev.clientY - rect.top, Math.exp(-ev.deltaY * 0.0015));
      }, { passive: false });
      let drag = null;
      frame.addEventListener("pointerdown", (ev) => {
        drag = { x: ev.clientX, y: ev.clientY, tx: this.state.tx, ty: this.state.ty };
        frame.setPointerCapture(ev.pointerId);
        frame.classList.add("dragging");
      });
      frame.addEventListener("pointermove", (ev) => {
        if (drag) {
          this.state.tx = drag.tx + ev.clientX - drag.x; this.state.ty = drag.ty + ev.clientY - drag.y;
          this.applyView();
        }
        const rect = frame.getBoundingClientRect();
        this.showPixel(ev.clientX - rect.left, ev.clientY - rect.top);
      });
      const end = () => { drag = null; frame.classList.remove("dragging"); };
      frame.addEventListener("pointerup", end);
      frame.addEventListener("pointercancel", end);
      frame.addEventListener("dblclick", () => this.resetView());
    }

    baseScale() { return (this.frames[0].clientWidth || 320) / this.W; }

    zoomAt(cx, cy, factor) {
      const s = this.state, z = Math.min(64, Math.max(1, s.zoom * factor)), f = z / s.zoom;
      s.tx = cx - (cx - s.tx) * f; s.ty = cy - (cy - s.ty) * f; s.zoom = z;
      this.applyView();
    }

    resetView() { Object.assign(this.state, { zoom: 1, tx: 0, ty: 0 }); this.applyView(); }

    applyView() {  // the same transform on every pane: synchronised zoom and pan
      const s = this.state, k = this.baseScale() * s.zoom;
      const fw = this.frames[0].clientWidth, fh = this.frames[0].clientHeight;
      s.tx = Math.min(0, Math.max(fw - this.W * k, s.tx));  // keep the image over the frame
      s.ty = Math.min(0, Math.max(fh - this.H * k, s.ty));
      for (const c of [this.canvas, this.errCanvas]) {
        c.style.width = this.W + "px"; c.style.height = this.H + "px";
        c.style.transform = `translate(${s.tx}px, ${s.ty}px) scale(${k})`;
      }
      this.root.dataset.zoom = s.zoom.toFixed(3);
    }

    showPixel(mx, my) {
      const k = this.baseScale() * this.state.zoom;
      const x = Math.floor((mx - this.state.tx) / k), y = Math.floor((my - this.state.ty) / k);
      if (x < 0 || y < 0 || x >= this.W || y >= this.H) return;
      const im = this.current(), i = y * this.W + x;
      const rgb = (p) => [0, 1, 2].map((c) => fmt(p[3 * i + c], 3)).join(" ");
      const err = this.errorMap(im, this.state.metric)[i];
      this.pixel.textContent = `(${x}, ${y})  ${im.method}: ${rgb(im.pixels)}  ·  reference: ` +
        `${rgb(this.scene.reference.pixels)}  ·  error: ${fmt(err)}`;
    }

    // ----- State changes -----
    current() { return this.byKey[this.state.method + "|" + this.state.budget]; }
    showingReference() { return this.state.hold !== this.state.pinned; }

    select(method, budget) {
      const s = this.state;
      if (method !== null) {
        s.method = method;
        if (!this.byKey[method + "|" + s.budget])
          s.budget = this.budgets.find((b) => this.byKey[method + "|" + b]);
      }
      if (budget !== null) {
        s.budget = budget;
        if (!this.byKey[s.method + "|" + budget])
          s.method = this.methods.find((m) => this.byKey[m + "|" + budget]);
      }
      this.update();
    }

    step(d) {
      const avail = this.methods.filter((m) => this.byKey[m + "|" + this.state.budget]);
      const i = avail.indexOf(this.state.method);
      this.select(avail[(i + d + avail.length) % avail.length], null);
    }

    setHold(v) { if (this.state.hold !== v) { this.state.hold = v; this.update(); } }
    setPinned(v) { this.state.pinned = v; this.update(); }
    setExposure(ev) {
      this.state.ev = Math.max(-10, Math.min(10, ev));
      this.exposure.value = String(this.state.ev);
      this.update();
    }
    cycleMetric() {
      const keys = Object.keys(METRICS);
      this.state.metric = keys[(keys.indexOf(this.state.metric) + 1) % keys.length];
      this.update();
    }

    // ----- Drawing -----
    update() {
      const s = this.state, im = this.current(), ref = this.showingReference();
      if (!im || !im.pixels) return;
      this.sel.method.value = s.method; this.sel.budget.value = s.budget; this.sel.metric.value = s.metric;
      this.evOut.textContent = (s.ev >= 0 ? "+" : "") + s.ev.toFixed(2) + " EV";
      this.flipBtn.setAttribute("aria-pressed", String(s.pinned));
      this.root.dataset.showing = ref ? "reference" : s.method;
      this.root.classList.toggle("showing-reference", ref);
      // Image pane
      const px = ref ? this.scene.reference.pixels : im.pixels, gain = 2 ** s.ev;
      const ctx = this.ctx, data = ctx.createImageData(this.W, this.H);
      for (let i = 0, j = 0; i < px.length; i += 3, j += 4) {
        data.data[j] = srgb8(px[i] * gain); data.data[j + 1] = srgb8(px[i + 1] * gain);
        data.data[j + 2] = srgb8(px[i + 2] * gain); data.data[j + 3] = 255;
      }
      ctx.putImageData(data, 0, 0);
      const refInfo = "reference (Mitsuba" + (this.scene.reference.spp ? `, ${this.scene.reference.spp} spp` : "") + ")";
      this.imgTitle.textContent = ref ? refInfo : `${s.method} · ${s.budget}`;
      // Error pane
      const err = this.errorMap(im, s.metric), vmax = s.errUser[s.metric] || s.errAuto[s.metric][s.budget], n = this.cmap.length - 1;
      const ectx = this.ectx, edata = ectx.createImageData(this.W, this.H);
      for (let i = 0; i < err.length; i++) {
        const t = Math.min(1, Math.max(0, err[i] / vmax)), c = this.cmap[Math.round(t * n)];
        edata.data[4 * i] = c[0]; edata.data[4 * i + 1] = c[1]; edata.data[4 * i + 2] = c[2];
        edata.data[4 * i + 3] = 255;
      }
      ectx.putImageData(edata, 0, 0);
      this.drawColorbar(vmax);
      this.drawStats(im, ref);
      this.drawMethodTable();
    }

    drawColorbar(vmax) {
      const ctx = this.cbar.getContext("2d"), n = this.cmap.length;
      this.cbar.width = n;
      for (let i = 0; i < n; i++) { ctx.fillStyle = `rgb(${this.cmap[i].join(",")})`; ctx.fillRect(i, 0, 1, 1); }
      const m = METRICS[this.state.metric];
      this.errMaxIn.min = String(m.lo); this.errMaxIn.max = String(m.hi);
      this.errMaxIn.value = String(Math.log10(vmax));
      this.ticks.textContent = "";
      for (const f of [0, 0.25, 0.5, 0.75, 1])
        this.ticks.append(el("span", { text: f === 1 ? "≥ " + fmt(vmax, 3) : fmt(f * vmax, 3) }));
    }

    drawStats(im, ref) {
      const unit = im.sample_unit || "spp";
      const rows = ref
        ? [["showing", "reference", "stat-showing"], ["SMAPE", "0 (reference)", "stat-smape"],
           ["relMSE", "0 (reference)", "stat-relmse"],
           ["Mitsuba", (this.scene.reference.variant || "?") + ", " + (this.scene.reference.spp || "?") + " spp"]]
        : [["showing", im.method + (im.biased ? " (biased)" : ""), "stat-showing"],
           ["SMAPE", fmt(im.smape), "stat-smape"], ["relMSE", fmt(im.relmse), "stat-relmse"],
           ["budget", im.budget], ["samples", fmt(im.samples, 0) + " " + unit],
           ["time", fmt(im.wall_time, 2) + " s"], ["seed", String(im.seed_index)]];
      const dl = el("dl");
      for (const [k, v, cls] of rows) dl.append(el("dt", { text: k }), el("dd", { class: cls || "", text: v }));
      const exr = ref ? this.scene.reference.exr : im.exr;
      this.statBox.textContent = "";
      this.statBox.append(dl);
      if (exr) this.statBox.append(el("a", { class: "exr", href: exr, text: "download EXR" }));
    }

    drawMethodTable() {
      const s = this.state, rows = this.methods.map((m) => this.byKey[m + "|" + s.budget]).filter(Boolean);
      const best = Math.min(...rows.map((r) => r.smape));
      const t = this.methodTable;
      t.textContent = "";
      t.append(el("thead", {}, el("tr", {}, el("th", { text: "at " + s.budget }),
        el("th", { text: "SMAPE" }), el("th", { text: "relMSE" }))));
      const tb = el("tbody");
      for (const r of rows) {
        const tr = el("tr", { class: (r.method === s.method ? "current " : "") + (r.smape === best ? "best" : ""),
                              title: "show " + r.method },
          el("td", { text: r.method + (r.biased ? " (biased)" : "") }),
          el("td", { class: "num", text: fmt(r.smape) }), el("td", { class: "num", text: fmt(r.relmse) }));
        tr.addEventListener("click", () => this.select(r.method, null));
        tb.append(tr);
      }
      t.append(tb);
    }
  }

  // ----- Keys: act on the active viewer -----
  const EDITABLE = new Set(["INPUT", "TEXTAREA"]);
  document.addEventListener("keydown", (ev) => {
    const v = CMIS.active || CMIS.viewers[0];
    if (!v || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    if (EDITABLE.has(ev.target.tagName) && ev.target.type !== "range") return;
    const k = ev.key.toLowerCase(), acts = {
      r: () => { if (!ev.repeat) v.setHold(true); }, t: () => v.setPinned(!v.state.pinned),
      "[": () => v.step(-1), "]": () => v.step(1), "-": () => v.setExposure(v.state.ev - 0.5),
      "=": () => v.setExposure(v.state.ev + 0.5), "+": () => v.setExposure(v.state.ev + 0.5),
      e: () => v.cycleMetric(), 0: () => v.resetView(),
    };
    if (acts[k]) { ev.preventDefault(); acts[k](); }
  });
  document.addEventListener("keyup", (ev) => {
    if (ev.key.toLowerCase() === "r") for (const v of CMIS.viewers) v.setHold(false);
  });
  window.addEventListener("blur", () => { for (const v of CMIS.viewers) v.setHold(false); });
  window.addEventListener("resize", () => { for (const v of CMIS.viewers) v.applyView(); });

  CMIS.start = async function () {
    const config = window.CMIS_CONFIG || {};
    const jobs = [];
    for (const root of document.querySelectorAll(".viewer[data-scene]")) {
      const scene = CMIS.scenes[root.dataset.scene];
      if (!scene) {
        root.innerHTML = "";
        root.append(el("p", { class: "worse", text: "The image data of this scene (html/…/data.js) is missing." }));
        continue;
      }
      const v = new Viewer(root, scene, config);
      CMIS.viewers.push(v);
      jobs.push(v.load().catch((e) => {
        console.error("cmis viewer " + scene.id + ": " + e);
        root.append(el("p", { class: "worse", text: "Could not decode the images: " + e }));
      }));
    }
    await Promise.all(jobs);
    CMIS.ready = true;
    document.body.dataset.ready = "1";
  };
})();
