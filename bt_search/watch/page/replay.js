"use strict";
(function () {
  const D = JSON.parse(document.getElementById("trace-data").textContent);
  // the live view's token: in the query where the server requires it on every request
  // (then passed on to the page's own requests), else in the fragment (choices carry it)
  const TOKEN_QUERY = /[?&]token=([^&#]+)/.exec(location.search);
  const TOKEN = (TOKEN_QUERY || /token=([^&]+)/.exec(location.hash) || [])[1] || null;
  let N = D.ticks.length;
  const byId = {};
  D.tree.nodes.forEach(function (n) { byId[n.id] = n; });
  const els = {};
  let current = 1;
  // the supervisor's selection (below): an object, or a region drawn on look regionLook
  let selected = null, question = null, region = null, regionLook = null;
  let dragFrom = null, dragged = false;
  const regionBox = document.getElementById("regionbox");
  // the bin's view: the colour picture or the depth the tree saw (#...&view=depth)
  let view = /[#&]view=depth/.test(location.hash) ? "depth" : "colour";

  function el(tag, attrs, text) {
    const e = document.createElement(tag);
    if (attrs) Object.keys(attrs).forEach(function (k) { e.setAttribute(k, attrs[k]); });
    if (text !== undefined && text !== null) e.textContent = String(text);
    return e;
  }
  function fmt(v) {
    if (v === null || v === undefined) return "";
    if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(3);
    if (Array.isArray(v)) return "[" + v.map(fmt).join(", ") + "]";
    if (typeof v === "object") return Object.keys(v).map(function (k) {
      return k + ": " + fmt(v[k]); }).join(", ");
    return String(v);
  }

  // what an action is on, as the trace names it: "object 5", or with image-only
  // perception "mask 2 (object 5)" / "mask 2" (a mask id is never called an object)
  function onWhat(a) {
    if (a.mask === undefined || a.mask === null) return "object " + a.object;
    return "mask " + a.mask + (a.object !== null && a.object !== undefined ?
      " (object " + a.object + ")" : "");
  }
  function chosenId(a) { return a.mask !== undefined && a.mask !== null ? a.mask : a.object; }

  // -- the tree: one .node per tree node, children nested inside it --
  function buildNode(n) {
    const box = el("div", {"class": "node", "data-node-id": n.id, "data-status": "not ticked"});
    const row = el("div", {"class": "row", "title": n.id});
    const toggle = el("span", {"class": "toggle"}, n.children.length ? "\u25be" : "");
    row.appendChild(toggle);
    row.appendChild(el("span", {"class": "name"}, n.name));
    row.appendChild(el("span", {"class": "type"}, n.type !== n.name ? n.type : ""));
    row.appendChild(el("span", {"class": "status"}, ""));
    row.appendChild(el("span", {"class": "msg"}, ""));
    box.appendChild(row);
    if (n.children.length) {
      row.style.cursor = "pointer";
      row.addEventListener("click", function () {
        box.classList.toggle("collapsed");
        toggle.textContent = box.classList.contains("collapsed") ? "\u25b8" : "\u25be";
      });
    }
    n.children.forEach(function (c) { box.appendChild(buildNode(byId[c])); });
    els[n.id] = box;
    return box;
  }
  D.tree.nodes.filter(function (n) { return n.parent === null; })
    .forEach(function (n) { document.getElementById("tree").appendChild(buildNode(n)); });

  // -- the bin: picture, object under the mouse, action marker --
  const img = document.getElementById("binimg");
  const overlay = document.getElementById("overlay");
  const labelCache = {};
  function labelsOf(key) {
    if (!(key in labelCache)) {
      const look = D.looks[key];
      if (!look.labels) { labelCache[key] = null; }
      else {
        const s = atob(look.labels);
        const a = new Uint8Array(s.length);
        for (let i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);
        labelCache[key] = a;
      }
    }
    return labelCache[key];
  }
  function pixelAt(ev) {  // [u, v] in pixels of the shown look under the mouse, or null
    const t = D.ticks[current - 1];
    if (!t || !t.look) return null;
    const look = D.looks[t.look], r = img.getBoundingClientRect();
    return [Math.floor((ev.clientX - r.left) / r.width * look.width),
            Math.floor((ev.clientY - r.top) / r.height * look.height)];
  }
  function labelAt(ev) {  // the label under the mouse (255: no object), -1 off the picture
    const p = pixelAt(ev);
    if (!p) return -1;
    const key = D.ticks[current - 1].look, look = D.looks[key], lab = labelsOf(key);
    const u = p[0], v = p[1];
    if (!lab || u < 0 || v < 0 || u >= look.width || v >= look.height) return -1;
    return lab[v * look.width + u];
  }
  img.addEventListener("mousemove", function (ev) {
    const t = D.ticks[current - 1];
    const id = labelAt(ev);
    if (id < 0) { img.title = ""; return; }
    const tgt = t.blackboard && t.blackboard.target_id;
    const word = D.looks[t.look].ids === "mask" ? "mask " : "object ";
    img.title = id === 255 ? (word === "mask " ? "no mask" : "no object") :
      word + id + (id === tgt ? " (target)" : "");
  });
  const SVG = "http://www.w3.org/2000/svg";
  function svg(tag, attrs, text) {
    const e = document.createElementNS(SVG, tag);
    Object.keys(attrs).forEach(function (k) { e.setAttribute(k, attrs[k]); });
    if (text !== undefined) e.textContent = text;
    return e;
  }
  const RED = "#ff3c3c";
  function at(p) { return [(p[0] + 0.5) * D.scale, (p[1] + 0.5) * D.scale]; }
  function segment(p, q, width, cls) {
    const a = at(p), b = at(q);
    overlay.appendChild(svg("line", {x1: a[0], y1: a[1], x2: b[0], y2: b[1], stroke: RED,
      "stroke-width": width, "stroke-linecap": "round", "class": cls}));
  }
  function drawMarks(m) {  // as bt_search/watch/pictures.py draws an action
    if (m.kind === "parallel_jaw") {
      segment(m.jaws[0], m.jaws[1], 2, "jaws");
      m.fingers.forEach(function (f) { segment(f[0], f[1], 3, "finger"); });
    } else if (m.kind === "suction") {
      const c = at(m.point);
      overlay.appendChild(svg("circle", {cx: c[0], cy: c[1], r: 5 * D.scale, fill: "none",
        stroke: RED, "stroke-width": 2, "class": "cup"}));
      overlay.appendChild(svg("circle", {cx: c[0], cy: c[1], r: 2, fill: RED,
        "class": "cup-centre"}));
    } else if (m.kind === "push") {
      segment(m.start, m.end, 2, "push");
      const a = at(m.start), b = at(m.end);
      const dx = b[0] - a[0], dy = b[1] - a[1], len = Math.hypot(dx, dy) || 1;
      const k = 0.15 * len, ux = dx / len, uy = dy / len;  // the head: 0.15 of the length
      const head = [[b[0] - k * (ux - uy * 0.5), b[1] - k * (uy + ux * 0.5)], b,
                    [b[0] - k * (ux + uy * 0.5), b[1] - k * (uy - ux * 0.5)]];
      overlay.appendChild(svg("polyline", {points: head.map(function (p) {
        return p.join(","); }).join(" "), fill: "none", stroke: RED, "stroke-width": 2,
        "class": "push-head"}));
    }
  }
  // the depth view: the look's 8-bit depth (255 nearest, 0 no reading) drawn grey as
  // pictures.depth_picture does, each mask tinted and outlined in its id's colour
  // (D.palette, pictures.MASK_BGR), the target ringed in amber; made once per look
  const depthViews = {};
  function renderDepth(key, im) {
    const look = D.looks[key], w = look.width, h = look.height, lab = labelsOf(key);
    const c = document.createElement("canvas");
    c.width = w; c.height = h;
    const ctx = c.getContext("2d");
    ctx.drawImage(im, 0, 0);
    const px = ctx.getImageData(0, 0, w, h), d = px.data;
    const tgt = look.target_id;
    for (let i = 0; i < w * h; i++) {
      const v = d[4 * i];
      let rgb = v ? 40 + Math.floor(215 * (v - 1) / 254) : 0;
      rgb = [rgb, rgb, rgb];
      const id = lab ? lab[i] : 255;
      const u = i % w, inside = function (j, ok) { return ok && lab[j] === id; };
      const edge = id !== 255 && !(inside(i - 1, u > 0) && inside(i + 1, u < w - 1) &&
        inside(i - w, i >= w) && inside(i + w, i < w * (h - 1)));
      if (id !== 255) {
        const col = D.palette[id % D.palette.length];
        rgb = edge ? col : rgb.map(function (g, k) { return Math.floor(0.55 * g + 0.45 * col[k]); });
      } else if (lab && tgt !== null && tgt !== undefined &&
                 ((u > 0 && lab[i - 1] === tgt) || (u < w - 1 && lab[i + 1] === tgt) ||
                  (i >= w && lab[i - w] === tgt) || (i < w * (h - 1) && lab[i + w] === tgt))) {
        rgb = [255, 215, 0];  // just outside the target: amber
      }
      d[4 * i] = rgb[0]; d[4 * i + 1] = rgb[1]; d[4 * i + 2] = rgb[2]; d[4 * i + 3] = 255;
    }
    ctx.putImageData(px, 0, 0);
    const big = document.createElement("canvas");
    big.width = w * D.scale; big.height = h * D.scale;
    const bctx = big.getContext("2d");
    bctx.imageSmoothingEnabled = false;
    bctx.drawImage(c, 0, 0, big.width, big.height);
    return big.toDataURL("image/png");
  }
  function depthView(key) {  // the depth view's data URI, or null while it is being made
    if (typeof depthViews[key] === "string") return depthViews[key];
    if (!depthViews[key]) {
      const im = new Image();
      depthViews[key] = im;
      im.onload = function () {
        depthViews[key] = renderDepth(key, im);
        const t = D.ticks[current - 1];
        if (view === "depth" && t && t.look === key) show(current);
      };
      im.src = D.looks[key].depth;
    }
    return null;
  }
  const CYAN = "#00d7ff";
  function lookCandidates(t) {  // each plan's latest candidates on t's look up to tick t
    const plans = {}, order = [];
    for (let i = 0; i < t.tick; i++) {
      const r = D.ticks[i];
      if (!r || r.look !== t.look || !r.candidates) continue;
      r.candidates.forEach(function (p) {
        const key = p.mask + "|" + p.policy;
        if (!(key in plans)) order.push(key);
        plans[key] = p;
      });
    }
    return order.map(function (k) { return plans[k]; });
  }
  function drawCandidates(plans) {  // small cyan marks, the quality beside each
    plans.forEach(function (p) {
      p.grasps.forEach(function (g, rank) {
        const m = g.marks;
        if (!m) return;
        const data = {"data-mask": p.mask, "data-policy": p.policy, "data-rank": rank,
          "data-quality": g.quality};
        let x, y;
        if (m.kind === "parallel_jaw") {
          const a = at(m.jaws[0]), b = at(m.jaws[1]);
          overlay.appendChild(svg("line", Object.assign({x1: a[0], y1: a[1], x2: b[0],
            y2: b[1], stroke: CYAN, "stroke-width": 1.5, "class": "candidate"}, data)));
          x = (a[0] + b[0]) / 2; y = (a[1] + b[1]) / 2;
        } else {
          const c = at(m.point);
          x = c[0]; y = c[1];
          overlay.appendChild(svg("circle", Object.assign({cx: x, cy: y, r: 3, fill: "none",
            stroke: CYAN, "stroke-width": 1.5, "class": "candidate"}, data)));
        }
        overlay.appendChild(svg("text", Object.assign({x: x + 4, y: y - 3, fill: CYAN,
          stroke: "#000", "stroke-width": 2, "paint-order": "stroke", "font-size": 9,
          "class": "candidate-q"}, data), g.quality.toFixed(2)));
      });
    });
  }
  function drawMaskIds(look, tgt) {  // "mask N" (image-only perception) or "N" at each mask
    Object.keys(look.centres || {}).forEach(function (k) {
      const c = look.centres[k], id = parseInt(k, 10);
      overlay.appendChild(svg("text", {x: (c[0] + 0.5) * D.scale, y: (c[1] + 0.5) * D.scale,
        "text-anchor": "middle", "dominant-baseline": "middle", fill: id === tgt ?
        "#ffd700" : "#fff", stroke: "#000", "stroke-width": 3, "paint-order": "stroke",
        "font-size": 11, "font-weight": "bold", "class": "mask-id", "data-mask": id},
        (look.ids === "mask" ? "mask " : "") + id));
    });
  }
  function drawBin(t) {
    while (overlay.firstChild) overlay.removeChild(overlay.firstChild);
    const cap = document.getElementById("caption");
    if (!t.look) { img.removeAttribute("src"); img.alt = "no look yet"; cap.textContent =
      "No observation yet at this tick."; return; }
    const look = D.looks[t.look];
    const depth = view === "depth" && look.depth ? depthView(t.look) : null;
    img.src = depth || look.image;
    document.body.setAttribute("data-view", depth ? "depth" : view === "depth" && look.depth ?
      "depth-pending" : "colour");
    const w = look.width * D.scale, h = look.height * D.scale;
    document.getElementById("binpane").style.width = w + "px";
    overlay.setAttribute("width", w); overlay.setAttribute("height", h);
    overlay.setAttribute("viewBox", "0 0 " + w + " " + h);
    let taken = 1;
    while (D.ticks[taken - 1].look !== t.look) taken++;
    if (regionLook !== null && regionLook !== t.look) {  // a region drawn on another look
      clearRegion();
      selected = null;
      document.getElementById("selected").textContent = "nothing selected";
    }
    const masks = look.ids === "mask";
    const tgt = t.blackboard ? t.blackboard.target_id : null;
    let text = "Look " + t.look + ", taken at tick " + taken +
      (taken < t.tick ? " (the latest look: what happened since is not in it)" : "") +
      (depth ? ": the depth the tree saw (near light, far dark; black: no reading)" : "") +
      (masks ? ". The tree's masks (image-only perception: mask ids, not object ids) " +
        "outlined" : ". Masks outlined") + (depth ? " and tinted by id" : "") +
      " with their ids; the target (amber) thick" +
      (masks ? "." : ", its whole silhouette dotted.");
    if (masks || depth) drawMaskIds(look, tgt);  // the depth view has no ids of its own
    const plans = lookCandidates(t);
    if (plans.length && document.getElementById("showcand").checked) {
      drawCandidates(plans);
      text += " In cyan: the image planner's best scored grasp candidates of each mask " +
        "and policy planned on this look, with their qualities.";
    }
    const a = t.action || (t.outcome && t.outcome.action);
    if (a && t.marks) {
      drawMarks(t.marks);
      text += " In red: the " + (t.action ? "planned " : "executed ") + a.primitive + " " +
        {parallel_jaw: "(the jaws and their fingers)", suction: "(the cup)",
         push: "(its path)"}[t.marks.kind] + " on " + onWhat(a) + " (quality " +
        fmt(a.quality) + ")" + (t.chooser ? ", chosen by " + t.chooser.name : "") + ".";
    } else if (a) {  // a version 1 trace: no camera model, mark what it was chosen on
      // (image-mode looks are keyed by mask ids: the mask, where the action names one)
      const c = look.centres && look.centres[String(chosenId(a))];
      if (c) {
        const x = (c[0] + 0.5) * D.scale, y = (c[1] + 0.5) * D.scale;
        overlay.appendChild(svg("circle", {cx: x, cy: y, r: 14, fill: "none",
          stroke: "#ff3c3c", "stroke-width": 3}));
        overlay.appendChild(svg("line", {x1: x - 20, y1: y, x2: x + 20, y2: y,
          stroke: "#ff3c3c", "stroke-width": 2}));
        overlay.appendChild(svg("line", {x1: x, y1: y - 20, x2: x, y2: y + 20,
          stroke: "#ff3c3c", "stroke-width": 2}));
        overlay.appendChild(svg("text", {x: x + 18, y: y - 16, fill: "#fff",
          stroke: "#000", "stroke-width": 3, "paint-order": "stroke",
          "font-size": 14, "font-weight": "bold"}, a.primitive + " " + chosenId(a)));
      }
      text += " Red cross: the " + (t.action ? "planned " : "executed ") + a.primitive +
        " on " + onWhat(a) + " (quality " + fmt(a.quality) + ")" +
        (t.chooser ? ", chosen by " + t.chooser.name : "") + ".";
    }
    if (t.outcome) text += " Outcome: " + t.outcome.outcome + " (" + t.outcome.message + ").";
    cap.textContent = text;
  }

  // -- the blackboard: tables --
  function table(headers, rows, rowClass) {
    const tb = el("table");
    if (headers) {
      const tr = el("tr");
      headers.forEach(function (h) { tr.appendChild(el("th", null, h)); });
      tb.appendChild(tr);
    }
    rows.forEach(function (r, i) {
      const tr = el("tr", rowClass ? {"class": rowClass(i)} : null);
      r.forEach(function (c, j) {
        tr.appendChild(el(j === 0 && !headers ? "th" : "td",
          typeof c === "number" ? {"class": "num"} : null, fmt(c)));
      });
      tb.appendChild(tr);
    });
    return tb;
  }
  function drawBlackboard(t) {
    const box = document.getElementById("blackboard");
    box.textContent = "";
    const bb = t.blackboard || {};
    const ep = bb.episode || {};
    const rows = [["tick status", t.status], ["target_id", bb.target_id],
      ["priority", bb.priority], ["action (blackboard)", bb.action],
      ["planned action", t.action ? t.action.primitive + " on " + onWhat(t.action) +
        " q=" + fmt(t.quality) : ""],
      ["chosen by", t.chooser ? t.chooser.name + " (" + t.chooser.id + ")" : ""],
      ["outcome", t.outcome ? t.outcome.outcome + ": " + t.outcome.message : ""]];
    Object.keys(ep).forEach(function (k) { rows.push(["episode." + k, ep[k]]); });
    Object.keys(bb).forEach(function (k) {
      if (["masks", "target_id", "priority", "action", "episode"].indexOf(k) >= 0) return;
      const v = bb[k];
      if (v && typeof v === "object" && !Array.isArray(v))
        Object.keys(v).forEach(function (j) { rows.push([k + "." + j, v[j]]); });
      else rows.push([k, v]);
    });
    box.appendChild(table(null, rows)).className = "kv";
    const masks = bb.masks || [];
    if (masks.length) {
      box.appendChild(el("h2", null, "Masks"));
      const acted = t.action ? chosenId(t.action) : null;
      box.appendChild(table(["id", "area", "centroid", "score"],
        masks.map(function (m) { return [m.id, m.area, m.centroid, m.score]; }),
        function (i) { return masks[i].id === bb.target_id ? "target" :
          (masks[i].id === acted ? "acted" : ""); }));
    }
    const plans = t.look ? lookCandidates(t) : [];
    if (plans.length) {
      box.appendChild(el("h2", null, "Grasp candidates"));
      box.appendChild(el("div", {"class": "legend"}, "The image planner's best scored " +
        "candidates on this look, per mask and policy, best first (the first is its plan)."));
      box.appendChild(table(["mask", "policy", "qualities"], plans.map(function (p) {
        return [p.mask, p.policy, p.grasps.map(function (g) {
          return g.quality.toFixed(2); }).join(" ")];
      }))).id = "candidates";
    }
    if (t.timing) {
      box.appendChild(el("h2", null, "Timing (s)"));
      box.appendChild(table(null, Object.keys(t.timing).map(function (k) {
        return [k, t.timing[k]]; }))).className = "kv";
    }
  }

  // -- v_t and reward over the episode's steps --
  function drawPlot(t) {
    const box = document.getElementById("plot");
    box.textContent = "";
    const steps = D.steps;
    if (!steps.length) { box.textContent = "No actions in this episode."; return; }
    const W = 400, H = 150, L = 34, R = 10, T = 10, B = 24;
    const s = svg("svg", {width: W, height: H, viewBox: "0 0 " + W + " " + H});
    let lo = 0, hi = 1;
    steps.forEach(function (p) { [p.v_t, p.reward].forEach(function (v) {
      if (typeof v === "number") { lo = Math.min(lo, v); hi = Math.max(hi, v); } }); });
    const n = steps.length;
    const X = function (i) { return L + (n === 1 ? (W - L - R) / 2 : i * (W - L - R) / (n - 1)); };
    const Y = function (v) { return T + (hi - v) / (hi - lo) * (H - T - B); };
    [lo, 0, hi].filter(function (v, i, a) { return a.indexOf(v) === i; }).forEach(function (v) {
      s.appendChild(svg("line", {x1: L, x2: W - R, y1: Y(v), y2: Y(v), stroke: "#ddd"}));
      s.appendChild(svg("text", {x: L - 4, y: Y(v) + 4, "text-anchor": "end",
        "font-size": 10}, v.toFixed(1)));
    });
    // the step done by this tick (the latest finished action)
    let done = 0;
    for (let i = 0; i < current; i++) if (D.ticks[i].step) done = D.ticks[i].step;
    if (done) s.appendChild(svg("line", {x1: X(done - 1), x2: X(done - 1), y1: T,
      y2: H - B, stroke: "#888", "stroke-dasharray": "3 3"}));
    [["v_t", "#1f6fd1"], ["reward", "#d17a1f"]].forEach(function (kc) {
      const pts = steps.map(function (p, i) { return X(i) + "," + Y(p[kc[0]]); });
      s.appendChild(svg("polyline", {points: pts.join(" "), fill: "none",
        stroke: kc[1], "stroke-width": 2}));
      steps.forEach(function (p, i) {
        s.appendChild(svg("circle", {cx: X(i), cy: Y(p[kc[0]]), r: 3, fill: kc[1]}));
      });
    });
    steps.forEach(function (p, i) {
      s.appendChild(svg("text", {x: X(i), y: H - 8, "text-anchor": "middle",
        "font-size": 10}, String(i + 1)));
    });
    box.appendChild(s);
    box.appendChild(el("div", {"class": "legend"},
      "x: action number; blue: v_t (the best grasp quality on the target before the action), " +
      "orange: reward; dashed: the last action done by this tick"));
  }

  // -- selecting a tick --
  function show(k) {
    k = Math.max(1, Math.min(N, k | 0));
    current = k;
    const t = D.ticks[k - 1];
    D.tree.nodes.forEach(function (n) {
      const st = (t.nodes[n.id] || {status: "not ticked", message: ""});
      const box = els[n.id];
      box.setAttribute("data-status", st.status);
      box.classList.toggle("chooser", !!(t.chooser && t.chooser.id === n.id));
      const row = box.firstChild;
      row.querySelector(".status").textContent = st.status;
      row.querySelector(".msg").textContent = st.message || "";
    });
    document.getElementById("slider").value = k;
    document.getElementById("ticklabel").textContent = "tick " + k + " of " + N +
      " \u2014 " + t.status + (t.step ? " \u2014 action " + t.step : "");
    document.body.setAttribute("data-tick", String(k));
    drawBin(t);
    drawBlackboard(t);
    drawPlot(t);
    const want = "#tick=" + k + (view === "depth" ? "&view=depth" : "") +
      (TOKEN && !TOKEN_QUERY ? "&token=" + TOKEN : "");
    if (location.hash !== want) {
      try { history.replaceState(null, "", want); } catch (e) { /* some file:// pages */ }
    }
  }
  function fromHash() {
    const m = /tick=(\d+)/.exec(location.hash);
    return m ? parseInt(m[1], 10) : N;
  }

  const slider = document.getElementById("slider");
  slider.max = String(Math.max(1, N));
  slider.addEventListener("input", function () { show(parseInt(slider.value, 10)); });
  document.getElementById("prev").addEventListener("click", function () { show(current - 1); });
  document.getElementById("next").addEventListener("click", function () { show(current + 1); });
  document.addEventListener("keydown", function (ev) {
    const step = {ArrowLeft: -1, ArrowRight: 1}[ev.key];
    if (step) { show(current + step); ev.preventDefault(); }
    else if (ev.key === "Home") { show(1); ev.preventDefault(); }
    else if (ev.key === "End") { show(N); ev.preventDefault(); }
  });
  window.addEventListener("hashchange", function () {
    view = /[#&]view=depth/.test(location.hash) ? "depth" : "colour";
    document.getElementById("view-" + view).checked = true;
    show(fromHash());
  });
  ["colour", "depth"].forEach(function (v) {
    const radio = document.getElementById("view-" + v);
    radio.checked = v === view;
    radio.addEventListener("change", function () {
      if (radio.checked) { view = v; show(current); }
    });
  });
  document.getElementById("showcand").addEventListener("change", function () {
    show(current);
  });

  function summary() {
    const r = D.result;
    document.getElementById("summary").textContent = r ?
      (r.success ? "SUCCESS" : "FAILURE" + (r.failure_mode ? " (" + r.failure_mode + ")" : "")) +
      " in " + r.n_actions + " action(s); heap of " + r.heap_size + ", target object " +
      r.target + ", seed " + D.seed + (D.heap_ref ? ", heap " + D.heap_ref.index + " of " +
      D.heap_ref.heap_file : "") : D.live ? "Live: the episode is running (" + N +
      " tick(s) so far)." : "The trace ends before the episode did.";
  }
  summary();
  if (N) show(fromHash());

  // -- the live view: poll the server for the ticks after the last one shown --
  function merge(u) {
    const follow = current >= N;  // showing the latest tick: keep showing the latest
    Object.keys(u.looks || {}).forEach(function (k) { D.looks[k] = u.looks[k]; });
    (u.ticks || []).forEach(function (t) { D.ticks[t.tick - 1] = t; });
    D.steps = u.steps || D.steps;
    D.result = u.result || null;
    const grew = D.ticks.length !== N;
    N = D.ticks.length;
    slider.max = String(Math.max(1, N));
    summary();
    if (N && grew) show(follow ? N : current);
  }
  // -- the supervisor (trees/human.yaml): click an object or draw a region, then Grasp
  // or Push. A region [u0, v0, u1, v1] (pixels of the look, ends included) is sent as it
  // is: the server chooses the visible mask with the largest overlap with it and refuses
  // one that overlaps none; the page says beforehand which object its label image finds.
  function clamped(p) {
    const look = D.looks[D.ticks[current - 1].look];
    return [Math.max(0, Math.min(look.width - 1, p[0])),
            Math.max(0, Math.min(look.height - 1, p[1]))];
  }
  function showBox(a, b, refused) {
    const look = D.looks[D.ticks[current - 1].look], r = img.getBoundingClientRect();
    const sx = r.width / look.width, sy = r.height / look.height;
    regionBox.style.left = Math.min(a[0], b[0]) * sx + "px";
    regionBox.style.top = Math.min(a[1], b[1]) * sy + "px";
    regionBox.style.width = (Math.abs(a[0] - b[0]) + 1) * sx + "px";
    regionBox.style.height = (Math.abs(a[1] - b[1]) + 1) * sy + "px";
    regionBox.classList.toggle("refused", !!refused);
    regionBox.hidden = false;
  }
  function regionObject(reg) {  // the label with the most pixels in reg (ties: smaller id)
    const key = D.ticks[current - 1].look, lab = labelsOf(key), w = D.looks[key].width;
    if (!lab) return undefined;  // no label image: only the server can say
    const count = {};
    for (let v = reg[1]; v <= reg[3]; v++) {
      for (let u = reg[0]; u <= reg[2]; u++) {
        const id = lab[v * w + u];
        if (id !== 255) count[id] = (count[id] || 0) + 1;
      }
    }
    let best = null;
    Object.keys(count).forEach(function (k) {
      const id = parseInt(k, 10);
      if (best === null || count[id] > count[best] || (count[id] === count[best] && id < best))
        best = id;
    });
    return best;
  }
  function clearRegion() {
    region = null; regionLook = null;
    regionBox.hidden = true;
    document.body.removeAttribute("data-region");
  }
  function pickRegion(a, b) {
    const reg = [Math.min(a[0], b[0]), Math.min(a[1], b[1]),
                 Math.max(a[0], b[0]), Math.max(a[1], b[1])];
    const guess = regionObject(reg), text = document.getElementById("selected");
    showBox(a, b, guess === null);
    if (guess === null) {  // refused here; a direct POST of it is refused by the server
      clearRegion();
      regionBox.hidden = false;
      selected = null;
      document.body.removeAttribute("data-selected");
      document.body.setAttribute("data-refused", reg.join(","));
      text.textContent = "Region [" + reg.join(", ") + "] refused: it overlaps no " +
        "object. Draw it over an object.";
    } else {
      region = reg; regionLook = D.ticks[current - 1].look;
      selected = guess === undefined ? null : guess;
      document.body.removeAttribute("data-refused");
      document.body.setAttribute("data-region", reg.join(","));
      document.body.setAttribute("data-selected", String(guess === undefined ? "" : guess));
      text.textContent = "selected: region [" + reg.join(", ") + "]" + (guess === undefined ?
        "" : ", object " + guess + " (the largest visible overlap)");
    }
    showQuestion(question);
  }
  function objectAt(ev) {
    const id = labelAt(ev);
    return id < 0 || id === 255 ? null : id;
  }
  function showQuestion(q) {
    question = q;
    const box = document.getElementById("choose");
    box.setAttribute("data-open", q ? "yes" : "no");
    document.getElementById("question").textContent = q ?
      "Your choice for action " + (q.step + 1) + ": visible objects " + q.visible.join(", ") +
      (q.target_id !== null ? " (target " + q.target_id + ")" : "") +
      (q.rejected ? ". Not possible: " + q.rejected.why : "") :
      (D.result ? "The episode ended." : "Waiting for the tree.");
    const ok = !!q && (selected !== null || region !== null);
    document.getElementById("grasp").disabled = !ok;
    document.getElementById("push").disabled = !ok;
  }
  function choose(primitive) {
    const body = {object: primitive === "give_up" ? null : selected, primitive: primitive};
    if (region !== null && primitive !== "give_up") { body.object = null; body.region = region; }
    if (TOKEN) body.token = TOKEN;
    fetch(D.live.choose + (TOKEN ? "?token=" + TOKEN : ""), {method: "POST",
      headers: {"Content-Type": "application/json"}, body: JSON.stringify(body)})
      .then(function (res) {
        return res.json().catch(function () { return {}; }).then(function (j) {
          const oid = j.object !== undefined ? j.object : body.object;
          document.getElementById("sent").textContent = res.ok ?
            "sent: " + primitive + (oid !== null ? " object " + oid : "") +
            (body.region ? " (the largest overlap with the region)" : "") :
            "not taken (" + res.status + (j.error ? ": " + j.error : "") + ")";
          document.body.setAttribute("data-sent", String(res.status));
        });
      });
  }
  if (D.live && D.live.choose) {
    document.getElementById("choose").hidden = false;
    img.draggable = false;
    img.addEventListener("mousedown", function (ev) {
      const p = pixelAt(ev);
      if (ev.button !== 0 || !p) return;
      ev.preventDefault();  // no native image drag
      dragFrom = {x: ev.clientX, y: ev.clientY, p: clamped(p)};
      dragged = false;
    });
    document.addEventListener("mousemove", function (ev) {
      if (!dragFrom) return;
      if (!dragged && Math.abs(ev.clientX - dragFrom.x) + Math.abs(ev.clientY - dragFrom.y) < 6)
        return;  // not yet a drag: a click may still wobble a little
      dragged = true;
      showBox(dragFrom.p, clamped(pixelAt(ev)), false);
    });
    document.addEventListener("mouseup", function (ev) {
      if (!dragFrom) return;
      const from = dragFrom.p;
      dragFrom = null;
      if (dragged) pickRegion(from, clamped(pixelAt(ev)));
    });
    img.addEventListener("click", function (ev) {
      if (dragged) { dragged = false; return; }  // the end of a drag, not a click
      const id = objectAt(ev);
      if (id === null) return;
      clearRegion();
      document.body.removeAttribute("data-refused");
      selected = id;
      document.getElementById("selected").textContent = "selected: object " + id;
      document.body.setAttribute("data-selected", String(id));
      showQuestion(question);
    });
    document.getElementById("grasp").addEventListener("click", function () { choose("grasp"); });
    document.getElementById("push").addEventListener("click", function () { choose("push"); });
    document.getElementById("giveup").addEventListener("click", function () {
      choose("give_up");
    });
  }
  if (D.live) {
    let misses = 0;
    const poll = function () {
      fetch(D.live.url + "?since=" + N + (TOKEN ? "&token=" + TOKEN : ""), {cache: "no-store"})
        .then(function (res) { return res.json(); })
        .then(function (u) {
          misses = 0;
          merge(u);
          if (D.live.choose) showQuestion(u.question || null);
          document.body.setAttribute("data-live", u.done ? "done" : "running");
          if (!u.done) setTimeout(poll, D.live.interval_ms);
        })
        .catch(function () {  // the server went away: retry a few times, then stop
          document.body.setAttribute("data-live", "offline");
          if (++misses < 5) setTimeout(poll, 1000);
        });
    };
    document.body.setAttribute("data-live", "running");
    poll();
  }
})();
