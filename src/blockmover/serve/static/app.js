// blockmover demo page: board drawing, dragging, scene loading and prediction display.
// Plain browser JavaScript, no libraries, no network beyond this server's /api.
"use strict";

(function () {
  const SVG_NS = "http://www.w3.org/2000/svg";
  // The board's geometry comes from the server's /api/health (blockmover.constants): block side
  // and table height in metres, and the board is [-BOARD, BOARD] in x and z.
  let SIDE, HALF, TABLE_Y, BOARD;
  const STACK_SHIFT = 0.025;    // drawing offset per stack level, so lower blocks stay visible

  // A world to start from when the server has no scenes: 10 blocks, one stack of two.
  const defaultWorld = () => [
    [-0.6, TABLE_Y, 0.55], [-0.2, TABLE_Y, 0.6], [0.35, TABLE_Y, 0.5],
    [-0.55, TABLE_Y, -0.05], [0.0, TABLE_Y, 0.0], [0.0, TABLE_Y + SIDE, 0.0],
    [0.6, TABLE_Y, 0.05], [-0.35, TABLE_Y, -0.55], [0.2, TABLE_Y, -0.5], [0.65, TABLE_Y, -0.6],
  ];
  const DEFAULT_INSTRUCTION = "move the block on the far right to the left of the top block";

  const state = {
    maxBlocks: null,     // from /api/health
    world: [],           // [[x, y, z], ...] as sent to the server
    original: null,      // the loaded world, for Reset
    scene: null,         // the loaded example (with true_source / true_target), or null
    modified: false,     // the world no longer equals the scene's
    labels: null,        // the blocks' labels (a labeled scene's digits or logos), or null
    asked: null,         // the instruction the shown prediction answered
    prediction: null,
    busy: false,
    drag: null,
  };

  const $ = (sel) => document.querySelector(sel);
  const board = $("#board");
  const splitSel = $("#split");
  const exampleSel = $("#example");
  const instructionBox = $("#instruction");
  const predictBtn = $("#predict");
  const readoutSel = $("#readout");
  const resultBox = $("#result");
  const errorBox = $("#error");

  // ---------------------------------------------------------------- helpers

  function svg(tag, attrs, parent) {
    const el = document.createElementNS(SVG_NS, tag);
    for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, String(v));
    if (parent) parent.appendChild(el);
    return el;
  }

  function el(tag, attrs, text) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
    if (text !== undefined) node.textContent = text;
    return node;
  }

  const fmt = (v, d = 3) => (typeof v === "number" && isFinite(v) ? v.toFixed(d) : "–");
  const fmtVec = (v, d = 3) => (Array.isArray(v) ? "[" + v.map((c) => fmt(c, d)).join(", ") + "]" : "–");
  const pct = (p) => (typeof p === "number" && isFinite(p) ? (100 * p).toFixed(1) + "%" : "–");
  const level = (y) => Math.max(0, Math.round((y - TABLE_Y) / SIDE));
  const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));

  function distBlocks(a, b) {
    if (!Array.isArray(a) || !Array.isArray(b)) return NaN;
    return Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]) / SIDE;
  }

  // Drawn position of a block (stacked blocks are nudged up-right).
  function drawPos(block) {
    const s = level(block[1]) * STACK_SHIFT;
    return { sx: block[0] + s, sy: -(block[2] + s) };
  }

  // Light grey to strong blue as the reference probability grows (sqrt so small ones show).
  function refColor(p) {
    const t = Math.sqrt(clamp(p || 0, 0, 1));
    const lo = [241, 243, 245], hi = [28, 110, 200];
    const c = lo.map((l, i) => Math.round(l + (hi[i] - l) * t));
    return { fill: `rgb(${c[0]},${c[1]},${c[2]})`, dark: t > 0.55 };
  }

  async function api(path, options) {
    let response;
    try {
      response = await fetch(path, options);
    } catch (err) {
      throw new Error("Could not reach the server: " + err.message);
    }
    let body = null;
    try {
      body = await response.json();
    } catch (err) {
      body = null;
    }
    if (!response.ok) {
      const msg = body && typeof body.error === "string" ? body.error : response.statusText;
      throw new Error(body && typeof body.error === "string" ? msg : `${msg} (HTTP ${response.status})`);
    }
    if (body === null) throw new Error("The server sent an answer that is not JSON.");
    return body;
  }

  function showError(message) {
    errorBox.textContent = message;
    errorBox.hidden = !message;
  }

  // ---------------------------------------------------------------- drawing

  function drawGrid() {
    const g = svg("g", { id: "grid" }, board);
    svg("rect", { x: -BOARD, y: -BOARD, width: 2 * BOARD, height: 2 * BOARD, class: "board-bg" }, g);
    board.setAttribute("viewBox", `${-BOARD - 0.16} ${-BOARD - 0.12} ${2 * BOARD + 0.28} ${2 * BOARD + 0.3}`);
    for (let k = -4; k <= 4; k++) {
      const v = (k * BOARD) / 4;
      const major = k % 2 === 0;
      const cls = Math.abs(v) < 1e-9 ? "grid axis" : major ? "grid major" : "grid";
      svg("line", { x1: v, y1: -BOARD, x2: v, y2: BOARD, class: cls }, g);
      svg("line", { x1: -BOARD, y1: v, x2: BOARD, y2: v, class: cls }, g);
      if (major) {
        const label = (Math.abs(v) < 1e-9 ? 0 : v).toString();
        svg("text", { x: v, y: BOARD + 0.06, class: "tick", "text-anchor": "middle" }, g).textContent = label;
        svg("text", { x: -BOARD - 0.03, y: -v + 0.018, class: "tick", "text-anchor": "end" }, g).textContent = label;
      }
    }
    svg("text", { x: BOARD, y: BOARD + 0.12, class: "axis-label", "text-anchor": "end" }, g).textContent = "x (m) →";
    svg("text", { x: -BOARD, y: -BOARD - 0.04, class: "axis-label", "text-anchor": "start" }, g).textContent = "↑ z (m)";
    svg("g", { id: "blocks" }, board);
    svg("g", { id: "overlay" }, board);
  }

  function drawBlocks() {
    const g = $("#blocks");
    g.replaceChildren();
    const refProbs = state.prediction && Array.isArray(state.prediction.reference_probs)
      ? state.prediction.reference_probs : null;
    const srcProbs = state.prediction && Array.isArray(state.prediction.source_probs)
      ? state.prediction.source_probs : null;
    // Lower blocks first so the top of a stack is drawn last (visible).
    const order = state.world.map((b, i) => i).sort((a, b) => state.world[a][1] - state.world[b][1]);
    for (const i of order) {
      const b = state.world[i];
      const { sx, sy } = drawPos(b);
      const lv = level(b[1]);
      const color = refColor(refProbs ? refProbs[i] : 0);
      const grp = svg("g", {
        class: "block" + (lv > 0 ? " stacked" : "") + (state.drag && state.drag.index === i ? " dragging" : ""),
        "data-index": i,
        transform: `translate(${sx} ${sy})`,
      }, g);
      let tip = `block ${i}${state.labels ? ` (${blockName(i)})` : ""}: x=${fmt(b[0])} y=${fmt(b[1])} z=${fmt(b[2])} m, level ${lv}`;
      if (refProbs) tip += `\nreference p=${pct(refProbs[i])}`;
      if (srcProbs) tip += `\nsource p=${pct(srcProbs[i])}`;
      svg("title", {}, grp).textContent = tip;
      svg("rect", { x: -HALF, y: -HALF, width: SIDE, height: SIDE, rx: 0.008, fill: color.fill, class: "face" }, grp);
      svg("text", { x: 0, y: 0.02, class: "label" + (color.dark ? " on-dark" : ""), "text-anchor": "middle" }, grp).textContent = blockName(i).length > 6 ? blockName(i).slice(0, 5) + "." : blockName(i);
      if (lv > 0) {
        svg("circle", { cx: HALF - 0.024, cy: -HALF + 0.024, r: 0.022, class: "level-badge" }, grp);
        svg("text", { x: HALF - 0.024, y: -HALF + 0.0355, class: "level-text", "text-anchor": "middle" }, grp).textContent = String(lv);
      }
    }
    // A block under another one has its number hidden: repeat it in a tag at its lower left.
    const tags = svg("g", { id: "covered-labels" }, g);
    state.world.forEach((b, i) => {
      const covered = state.world.some((o, j) => j !== i && level(o[1]) > level(b[1]) &&
        Math.abs(o[0] - b[0]) < 0.9 * SIDE && Math.abs(o[2] - b[2]) < 0.9 * SIDE);
      if (!covered) return;
      const { sx, sy } = drawPos(b);
      const w = 0.03 + 0.024 * String(i).length;
      svg("rect", { x: sx - HALF - w + 0.012, y: sy + HALF - 0.03, width: w, height: 0.05, rx: 0.012, class: "covered-pill" }, tags);
      svg("text", { x: sx - HALF - w / 2 + 0.012, y: sy + HALF + 0.008, class: "covered-text", "text-anchor": "middle" }, tags).textContent = String(i);
    });
  }

  function cross(parent, x, z, size, attrs) {
    const g = svg("g", attrs, parent);
    svg("line", { x1: x - size, y1: -z - size, x2: x + size, y2: -z + size }, g);
    svg("line", { x1: x - size, y1: -z + size, x2: x + size, y2: -z - size }, g);
    return g;
  }

  // The example's truth holds only for its own world and its own sentence.
  function truthHolds(text) {
    return Boolean(state.scene) && !state.modified &&
      String(text || "").trim() === String(state.scene.instruction || "").trim();
  }

  function blockName(i) {
    return state.labels && typeof state.labels[i] === "string" ? state.labels[i] : String(i);
  }

  function drawOverlay() {
    const g = $("#overlay");
    g.replaceChildren();
    const n = state.world.length;
    // Ground truth, only while the world and the sentence are exactly the scene's.
    if (truthHolds(state.prediction ? state.asked : instructionBox.value)) {
      const ts = state.scene.true_source;
      if (Number.isInteger(ts) && ts >= 0 && ts < n) {
        const { sx, sy } = drawPos(state.world[ts]);
        svg("circle", { id: "true-source", "data-index": ts, cx: sx, cy: sy, r: 0.128, class: "true-mark" }, g);
      }
      const tt = state.scene.true_target;
      if (Array.isArray(tt) && tt.length === 3) {
        svg("rect", { x: tt[0] - HALF, y: -tt[2] - HALF, width: SIDE, height: SIDE, class: "true-ghost" }, g);
        cross(g, tt[0], tt[2], 0.045, { id: "true-target", class: "true-cross", "data-x": tt[0], "data-z": tt[2] });
      }
    }
    const p = state.prediction;
    if (!p) return;
    const ref = p.reference;
    if (Number.isInteger(ref) && ref >= 0 && ref < n) {
      const { sx, sy } = drawPos(state.world[ref]);
      svg("rect", { id: "pred-reference", "data-index": ref, x: sx - HALF - 0.018, y: sy - HALF - 0.018, width: SIDE + 0.036, height: SIDE + 0.036, class: "ref-mark" }, g);
    }
    const t = p.target;
    const q = p.placed_target;
    const src = p.source;
    const isPoint = (v) => Array.isArray(v) && v.length === 3 && v.every((c) => typeof c === "number");
    const hasTarget = isPoint(t);
    const hasPlaced = isPoint(q);
    // The arrow goes where the block goes: the placed target when there is one.
    const end = hasPlaced ? q : t;
    if (Number.isInteger(src) && src >= 0 && src < n) {
      const { sx, sy } = drawPos(state.world[src]);
      if (hasTarget) svg("line", { x1: sx, y1: sy, x2: end[0], y2: -end[2], class: "move-arrow" }, g);
      svg("circle", { id: "pred-source", "data-index": src, cx: sx, cy: sy, r: 0.108, class: "pred-mark" }, g);
    }
    if (hasPlaced) {
      // The placed block, drawn as blocks are (stacked ones nudged), with its level.
      const lv = level(q[1]);
      const { sx, sy } = drawPos(q);
      const grp = svg("g", { id: "pred-placed", class: "placed", "data-x": q[0], "data-y": q[1], "data-z": q[2], "data-level": lv, transform: `translate(${sx} ${sy})` }, g);
      svg("title", {}, grp).textContent = `placed target: x=${fmt(q[0])} y=${fmt(q[1])} z=${fmt(q[2])} m, level ${lv}`;
      svg("rect", { x: -HALF, y: -HALF, width: SIDE, height: SIDE, rx: 0.008, class: "placed-face" }, grp);
      if (lv > 0) {
        svg("circle", { cx: HALF - 0.024, cy: -HALF + 0.024, r: 0.022, class: "level-badge" }, grp);
        svg("text", { x: HALF - 0.024, y: -HALF + 0.0355, class: "level-text", "text-anchor": "middle" }, grp).textContent = String(lv);
      }
    }
    if (hasTarget) {
      svg("rect", { x: t[0] - HALF, y: -t[2] - HALF, width: SIDE, height: SIDE, class: "pred-ghost" }, g);
      cross(g, t[0], t[2], 0.05, { id: "pred-target", class: "pred-cross", "data-x": t[0], "data-y": t[1], "data-z": t[2] });
    }
  }

  function redraw() {
    drawBlocks();
    drawOverlay();
    const status = $("#world-status");
    if (state.scene) {
      status.textContent = `${state.scene.split} example ${state.scene.index} (${state.scene.id}), ` +
        `${state.world.length} blocks` + (state.modified ? " — moved by you, truth hidden" : "");
    } else {
      status.textContent = `built-in world, ${state.world.length} blocks` + (state.modified ? " — moved by you" : "");
    }
  }

  // ---------------------------------------------------------------- result panel

  function row(dl, term, value, cls) {
    dl.appendChild(el("dt", {}, term));
    const dd = el("dd", cls ? { class: cls } : {});
    if (value instanceof Node) dd.appendChild(value); else dd.textContent = value;
    dl.appendChild(dd);
    return dd;
  }

  function weightChips(pairs, kind) {
    const wrap = el("div", { class: "chips " + kind });
    const weights = pairs.map((p) => Number(p[1])).filter((w) => isFinite(w));
    const max = Math.max(1e-9, ...weights.map(Math.abs));
    for (const pair of pairs) {
      const w = Number(pair[1]);
      const chip = el("span", { class: "chip", title: `${pair[0]}: ${fmt(w, 3)}` }, String(pair[0]));
      const t = isFinite(w) ? Math.abs(w) / max : 0;
      chip.style.setProperty("--w", t.toFixed(3));
      if (t > 0.6) chip.classList.add("strong");
      wrap.appendChild(chip);
    }
    return wrap;
  }

  function renderResult() {
    const p = state.prediction;
    resultBox.replaceChildren();
    if (!p) {
      resultBox.appendChild(el("p", { class: "placeholder" }, "Type an instruction and press Predict."));
      return;
    }
    resultBox.appendChild(el("h2", {}, "Prediction"));
    const dl = el("dl", { class: "numbers" });
    resultBox.appendChild(dl);
    const sp = Array.isArray(p.source_probs) ? p.source_probs[p.source] : undefined;
    const srcDd = row(dl, "Source", "", "pred");
    srcDd.appendChild(el("span", { id: "result-source", "data-index": p.source }, `block ${p.source}`));
    srcDd.appendChild(el("span", { class: "prob" }, `p = ${pct(sp)}`));
    const rp = Array.isArray(p.reference_probs) ? p.reference_probs[p.reference] : undefined;
    const refDd = row(dl, "Reference", `block ${p.reference}`, "refval");
    refDd.appendChild(el("span", { class: "prob" }, `p = ${pct(rp)}`));
    const off = p.offset;
    const offBlocks = Array.isArray(off) ? off.map((v) => v / SIDE) : null;
    row(dl, "Offset", `${fmtVec(off)} m`);
    if (offBlocks) row(dl, "", `${fmtVec(offBlocks, 2)} blocks`, "sub");
    row(dl, "Target (raw)", `${fmtVec(p.target)} m`, "pred");
    const placed = Array.isArray(p.placed_target) ? p.placed_target : null;
    if (placed) {
      const dd = row(dl, "Placed target", "", "placed");
      dd.appendChild(el("span", { id: "result-placed" }, `${fmtVec(placed)} m`));
      dd.appendChild(el("span", { class: "prob" }, level(placed[1]) > 0 ? `level ${level(placed[1])}` : "on the table"));
    }
    if (typeof p.readout === "string") row(dl, "Read-out", p.readout, "sub");

    const truth = truthHolds(state.asked) ? state.scene : null;
    if (state.scene && !truth) {
      row(dl, "Truth", state.modified ? "not shown: the world was moved" : "not shown: the instruction is not the example's own", "sub");
    }
    if (truth) {
      const ok = truth.true_source === p.source;
      const dd = row(dl, "True source", `block ${truth.true_source}`, "truth");
      dd.appendChild(el("span", { class: ok ? "badge ok" : "badge bad" }, ok ? "correct" : "wrong"));
      if (Array.isArray(truth.true_target)) {
        row(dl, "True target", `${fmtVec(truth.true_target)} m`, "truth");
        row(dl, "Target error", `${fmt(distBlocks(p.target, truth.true_target), 2)} block lengths`);
        if (placed) row(dl, "Placed error", `${fmt(distBlocks(placed, truth.true_target), 2)} block lengths`);
      }
    }
    const unknown = Array.isArray(p.unknown_words) ? p.unknown_words : [];
    row(dl, "Unknown words", unknown.length ? unknown.join(", ") : "none", unknown.length ? "warn" : "");
    if (typeof p.elapsed_ms === "number") row(dl, "Time", `${fmt(p.elapsed_ms, 1)} ms`, "sub");

    for (const [key, title, kind] of [
      ["source_word_weights", "Source attention over words", "src"],
      ["reference_word_weights", "Reference attention over words", "ref"],
    ]) {
      if (Array.isArray(p[key]) && p[key].length) {
        resultBox.appendChild(el("h3", {}, title));
        resultBox.appendChild(weightChips(p[key], kind));
      }
    }

    if (Array.isArray(p.source_probs) && Array.isArray(p.reference_probs)) {
      resultBox.appendChild(el("h3", {}, "Per block"));
      const table = el("table", { class: "probs" });
      const head = el("tr");
      for (const h of ["block", "source p", "reference p"]) head.appendChild(el("th", {}, h));
      table.appendChild(head);
      const order = p.source_probs.map((v, i) => i)
        .sort((a, b) => (p.source_probs[b] + p.reference_probs[b]) - (p.source_probs[a] + p.reference_probs[a]));
      for (const i of order.slice(0, 5)) {
        const tr = el("tr");
        tr.appendChild(el("td", {}, String(i)));
        tr.appendChild(el("td", i === p.source ? { class: "pred" } : {}, pct(p.source_probs[i])));
        tr.appendChild(el("td", i === p.reference ? { class: "refcol" } : {}, pct(p.reference_probs[i])));
        table.appendChild(tr);
      }
      resultBox.appendChild(table);
      if (order.length > 5) resultBox.appendChild(el("p", { class: "sub" }, "top 5 blocks; hover a block for its numbers"));
    }
  }

  function clearPrediction(stale) {
    if (!state.prediction) return;
    state.prediction = null;
    renderResult();
    if (stale) resultBox.prepend(el("p", { class: "placeholder" }, "The world changed: press Predict again."));
  }

  // ---------------------------------------------------------------- dragging

  function toBoard(evt) {
    const pt = board.createSVGPoint();
    pt.x = evt.clientX;
    pt.y = evt.clientY;
    const m = board.getScreenCTM();
    const p = m ? pt.matrixTransform(m.inverse()) : { x: 0, y: 0 };
    return { x: p.x, z: -p.y };
  }

  board.addEventListener("pointerdown", (evt) => {
    const grp = evt.target.closest && evt.target.closest(".block");
    if (!grp || evt.button !== 0) return;
    const index = Number(grp.getAttribute("data-index"));
    const at = toBoard(evt);
    const b = state.world[index];
    state.drag = { index, dx: b[0] - at.x, dz: b[2] - at.z, moved: false };
    board.setPointerCapture(evt.pointerId);
    board.classList.add("is-dragging");
    evt.preventDefault();
  });

  board.addEventListener("pointermove", (evt) => {
    const at = toBoard(evt);
    $("#cursor").textContent = Math.abs(at.x) <= BOARD && Math.abs(at.z) <= BOARD
      ? `x = ${fmt(at.x, 2)}, z = ${fmt(at.z, 2)} m` : "";
    if (!state.drag) return;
    const b = state.world[state.drag.index];
    b[0] = clamp(at.x + state.drag.dx, -BOARD, BOARD);
    b[2] = clamp(at.z + state.drag.dz, -BOARD, BOARD);
    if (!state.drag.moved) {
      state.drag.moved = true;
      state.modified = true;
      clearPrediction(true);
    }
    redraw();
  });

  function endDrag(evt) {
    if (!state.drag) return;
    state.drag = null;
    board.classList.remove("is-dragging");
    if (board.hasPointerCapture && board.hasPointerCapture(evt.pointerId)) board.releasePointerCapture(evt.pointerId);
    redraw();
  }
  board.addEventListener("pointerup", endDrag);
  board.addEventListener("pointercancel", endDrag);
  board.addEventListener("pointerleave", () => { $("#cursor").textContent = ""; });

  // ---------------------------------------------------------------- scenes

  function setWorld(world, scene) {
    state.world = world.map((b) => b.slice());
    state.original = world.map((b) => b.slice());
    state.scene = scene;
    state.labels = scene && Array.isArray(scene.labels) ? scene.labels.slice() : null;
    state.modified = false;
    state.prediction = null;
    showError("");
    renderResult();
    redraw();
  }

  async function loadSplit(split) {
    exampleSel.replaceChildren();
    const data = await api(`/api/scenes?split=${encodeURIComponent(split)}`);
    data.ids.forEach((id, i) => exampleSel.appendChild(el("option", { value: i }, `${i}: ${id}`)));
    exampleSel.disabled = data.ids.length === 0;
    return data.ids.length;
  }

  async function loadExample(split, index) {
    const scene = await api(`/api/scenes/${encodeURIComponent(split)}/${index}`);
    setWorld(scene.world, scene);
    instructionBox.value = scene.instruction || "";
  }

  async function guarded(fn) {
    try {
      await fn();
    } catch (err) {
      showError(err.message);
    }
  }

  splitSel.addEventListener("change", () => guarded(async () => {
    const n = await loadSplit(splitSel.value);
    if (n > 0) await loadExample(splitSel.value, 0);
  }));
  exampleSel.addEventListener("change", () => guarded(() => loadExample(splitSel.value, Number(exampleSel.value))));
  $("#random").addEventListener("click", () => guarded(async () => {
    const n = exampleSel.options.length;
    if (!n) return;
    exampleSel.selectedIndex = Math.floor(Math.random() * n);
    await loadExample(splitSel.value, Number(exampleSel.value));
  }));
  $("#reset").addEventListener("click", () => {
    if (state.original) {
      const instruction = instructionBox.value;
      setWorld(state.original, state.scene);
      instructionBox.value = instruction;
    }
  });

  // ---------------------------------------------------------------- predict

  async function predict() {
    if (state.busy) return;
    state.busy = true;
    predictBtn.disabled = true;
    predictBtn.textContent = "Predicting…";
    showError("");
    try {
      const result = await api("/api/predict", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(Object.assign(
          { world: state.world, instruction: instructionBox.value },
          state.labels ? { labels: state.labels } : {},
          readoutSel && readoutSel.value ? { readout: readoutSel.value } : {})),
      });
      state.prediction = result;
      state.asked = instructionBox.value;
      renderResult();
      redraw();
    } catch (err) {
      state.prediction = null;
      renderResult();
      redraw();
      showError(err.message);
    } finally {
      state.busy = false;
      predictBtn.disabled = false;
      predictBtn.textContent = "Predict";
    }
  }

  $("#predict-form").addEventListener("submit", (evt) => {
    evt.preventDefault();
    predict();
  });
  instructionBox.addEventListener("keydown", (evt) => {
    if (evt.key === "Enter" && !evt.shiftKey && !evt.isComposing) {
      evt.preventDefault();
      predict();
    }
  });

  // The read-out switch: the server's own first (a request without `readout`), then each one.
  function setReadouts(readouts, own) {
    if (!readoutSel) return;
    readoutSel.replaceChildren();
    readoutSel.appendChild(el("option", { value: "" }, own ? `default (${own})` : "default"));
    for (const r of Array.isArray(readouts) ? readouts : []) readoutSel.appendChild(el("option", { value: r }, r));
  }
  if (readoutSel) readoutSel.addEventListener("change", () => { if (state.prediction) predict(); });

  // ---------------------------------------------------------------- start

  async function start() {
    let splits = [];
    let note = "";
    try {
      const health = await api("/api/health");
      ({ block_length: SIDE, table_y: TABLE_Y, board_half_extent: BOARD } = health);
      HALF = SIDE / 2;
      state.maxBlocks = health.max_blocks;
      splits = health.splits || [];
      note = health.scenes_note || "";
      setReadouts(health.readouts, health.readout);
      drawGrid();
      setWorld(defaultWorld(), null);
      instructionBox.value = DEFAULT_INSTRUCTION;
    } catch (err) {
      showError(err.message);
    }
    splitSel.replaceChildren();
    for (const s of splits) splitSel.appendChild(el("option", { value: s }, s));
    splitSel.disabled = exampleSel.disabled = splits.length === 0;
    $("#random").disabled = splits.length === 0;
    if (!splits.length) {
      splitSel.appendChild(el("option", { value: "" }, "no scenes"));
      if (note) status.textContent = `built-in world (no dev/test scenes: ${note})`;
    } else {
      await guarded(async () => {
        const n = await loadSplit(splits[0]);
        if (n > 0) await loadExample(splits[0], 0);
      });
    }
    document.body.setAttribute("data-ready", "true");
  }

  start();
})();
