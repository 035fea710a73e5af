// The front end of escherkit's TileEditor (an anywidget ES module).
//
// Two SVG panels: the tile (its mesh, its sides coloured by pairing, mirrors dashed, the
// handles) and its tiling (the tile's outline once in <defs>, one <use> per copy with the
// copy's affine map and colour). Dragging a handle sends its target to the kernel, at most
// one message in flight: the kernel fits the tile, sends the new geometry and an "ack",
// and only then is the latest mouse position sent (a slow fit drops intermediate
// positions, it never queues them). The panels show only what the kernel sent, so every
// picture is a tile that passed check_tile.

const NS = "http://www.w3.org/2000/svg";
const INK = "#26242b";

function svgEl(tag, attrs = {}, parent = null) {
  const el = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (parent) parent.appendChild(el);
  return el;
}

function panel(parent, size, cls) {
  const svg = svgEl("svg", { width: size, height: size, class: cls,
                             viewBox: `0 0 ${size} ${size}` }, parent);
  svg.style.background = "#f7f4ee";
  svg.style.border = "1px solid #ddd";
  svg.style.touchAction = "none";
  const world = svgEl("g", { class: "ek-world" }, svg);
  return { svg, world };
}

// world (x right, y up) window [xmin, xmax, ymin, ymax] -> the panel's pixels
function setWindow(p, view, size) {
  const [x0, x1, y0, y1] = view;
  const s = Math.min(size / (x1 - x0), size / (y1 - y0));
  const cx = 0.5 * (x0 + x1), cy = 0.5 * (y0 + y1);
  p.world.setAttribute("transform",
    `matrix(${s} 0 0 ${-s} ${size / 2 - s * cx} ${size / 2 + s * cy})`);
  p.scale = s;
}

function pathOf(V, ids, close) {
  let d = "";
  ids.forEach((i, j) => { d += (j ? "L" : "M") + V[2 * i] + " " + V[2 * i + 1]; });
  return close ? d + "Z" : d;
}

function render({ model, el }) {
  const uid = "ek" + Math.random().toString(36).slice(2, 10);
  const size = model.get("size") || 360;
  const root = document.createElement("div");
  root.className = "ek-editor";
  root.style.display = "flex";
  root.style.gap = "8px";
  root.style.userSelect = "none";
  el.appendChild(root);
  const tileP = panel(root, size, "ek-tile-panel");
  const tilingP = panel(root, size, "ek-tiling-panel");
  const defs = svgEl("defs", {}, tilingP.svg);
  // vector-effect is not inherited: the referenced path itself keeps its strokes thin
  const tilePath = svgEl("path", { id: uid + "-tile", "vector-effect": "non-scaling-stroke" },
                         defs);
  const copies = svgEl("g", { class: "ek-tiling" }, tilingP.world);
  const meshPath = svgEl("path", { class: "ek-mesh", fill: "none", stroke: "#bbb",
                                   "stroke-width": 0.6, "vector-effect": "non-scaling-stroke" },
                         tileP.world);
  const fill = svgEl("path", { class: "ek-fill", fill: "#d6c2a0", "fill-opacity": 0.45,
                               stroke: "none" }, tileP.world);
  tileP.world.insertBefore(fill, meshPath);
  const sidesG = svgEl("g", { class: "ek-sides" }, tileP.world);
  const handlesG = svgEl("g", { class: "ek-handles" }, tileP.world);
  const cursor = svgEl("circle", { class: "ek-cursor", r: 5, fill: "none", stroke: INK,
                                   "stroke-dasharray": "2 2", visibility: "hidden" },
                       tileP.svg);

  let dragging = null;      // {k, pointerId}
  let pending = null;       // latest {k, x, y} not sent yet
  let inflight = false;
  let ending = false;
  let seq = 0;

  function toWorld(evt) {
    const pt = tileP.svg.createSVGPoint();
    pt.x = evt.clientX; pt.y = evt.clientY;
    const m = tileP.world.getScreenCTM().inverse();
    const w = pt.matrixTransform(m);
    return [w.x, w.y];
  }

  function flush() {
    if (inflight) return;
    if (pending) {
      seq += 1;
      inflight = true;
      const msg = { type: ending ? "end" : "drag", k: pending.k, x: pending.x,
                    y: pending.y, seq };
      if (ending) { ending = false; }
      pending = null;
      model.send(msg);
      root.dataset.sent = String(seq);
    } else if (ending) {
      ending = false;
    }
  }

  model.on("msg:custom", (msg) => {
    if (msg && msg.type === "ack") {
      inflight = false;
      root.dataset.acked = String(msg.seq);
      flush();
    }
  });

  function drawMesh() {
    const mesh = model.get("mesh");
    const geo = model.get("geometry");
    if (!mesh || !geo || !geo.V) return;
    const V = geo.V;
    setWindow(tileP, geo.tile_view, size);
    setWindow(tilingP, geo.tiling_view, size);
    fill.setAttribute("d", pathOf(V, mesh.loop, true));
    if (model.get("show_mesh")) {
      let d = "";
      for (let f = 0; f < mesh.faces.length; f += 3) {
        const a = mesh.faces[f], b = mesh.faces[f + 1], c = mesh.faces[f + 2];
        d += `M${V[2 * a]} ${V[2 * a + 1]}L${V[2 * b]} ${V[2 * b + 1]}L${V[2 * c]} ${V[2 * c + 1]}Z`;
      }
      meshPath.setAttribute("d", d);
    } else {
      meshPath.setAttribute("d", "");
    }
    // sides: one polyline each, in its pairing's colour (mirrors dashed ink)
    while (sidesG.children.length < mesh.sides.length) {
      svgEl("path", { fill: "none", "vector-effect": "non-scaling-stroke",
                      "stroke-linecap": "round" }, sidesG);
    }
    while (sidesG.children.length > mesh.sides.length) sidesG.lastChild.remove();
    mesh.sides.forEach((s, i) => {
      const p = sidesG.children[i];
      p.setAttribute("d", pathOf(V, s.ids, false));
      p.setAttribute("stroke", s.colour);
      p.setAttribute("stroke-width", s.mirror ? 2 : 3);
      if (s.mirror) p.setAttribute("stroke-dasharray", "5 4");
      else p.removeAttribute("stroke-dasharray");
    });
    // handles
    const hs = mesh.handles;
    while (handlesG.children.length < hs.length) {
      const c = svgEl("circle", { class: "ek-handle", "vector-effect": "non-scaling-stroke" },
                      handlesG);
      c.style.cursor = "grab";
      svgEl("title", {}, c);
      c.addEventListener("pointerdown", onDown);
    }
    while (handlesG.children.length > hs.length) handlesG.lastChild.remove();
    const r = 6 / (tileP.scale || 1);
    hs.forEach((h, k) => {
      const c = handlesG.children[k];
      c.setAttribute("cx", V[2 * h.v]);
      c.setAttribute("cy", V[2 * h.v + 1]);
      c.setAttribute("r", h.kind === "corner" ? 1.2 * r : r);
      c.setAttribute("fill", h.freedom === "fixed" ? "#fff" : h.colour);
      c.setAttribute("stroke", INK);
      c.setAttribute("stroke-width", 1.2);
      c.dataset.k = String(k);
      c.firstChild.textContent = `handle ${k}: ${h.note}`;
    });
    // the tiling: the outline once, a <use> per copy
    tilePath.setAttribute("d", pathOf(V, mesh.loop, true));
    const maps = geo.maps, fills = geo.fills;
    while (copies.children.length < maps.length) {
      const u = svgEl("use", { stroke: INK, "stroke-width": 0.8,
                               "vector-effect": "non-scaling-stroke" }, copies);
      u.setAttribute("href", "#" + uid + "-tile");
    }
    while (copies.children.length > maps.length) copies.lastChild.remove();
    maps.forEach((m, k) => {
      const u = copies.children[k];
      u.setAttribute("transform", `matrix(${m[0]} ${m[3]} ${m[1]} ${m[4]} ${m[2]} ${m[5]})`);
      u.setAttribute("fill", fills[k]);
      u.setAttribute("stroke-width", k === 0 ? 2 : 0.8);
    });
    root.dataset.version = String(geo.version);
    copies.dataset.version = String(geo.version);
  }

  function onDown(evt) {
    const k = Number(evt.currentTarget.dataset.k);
    evt.preventDefault();
    tileP.svg.setPointerCapture(evt.pointerId);
    dragging = { k, pointerId: evt.pointerId };
    model.send({ type: "start", k });
    const [x, y] = toWorld(evt);
    cursor.setAttribute("visibility", "visible");
    moveCursor(evt);
    root.dataset.dragging = String(k);
  }

  function moveCursor(evt) {
    const rect = tileP.svg.getBoundingClientRect();
    cursor.setAttribute("cx", evt.clientX - rect.left);
    cursor.setAttribute("cy", evt.clientY - rect.top);
  }

  tileP.svg.addEventListener("pointermove", (evt) => {
    if (!dragging || evt.pointerId !== dragging.pointerId) return;
    moveCursor(evt);
    const [x, y] = toWorld(evt);
    pending = { k: dragging.k, x, y };
    flush();
  });

  function onUp(evt) {
    if (!dragging || evt.pointerId !== dragging.pointerId) return;
    const [x, y] = toWorld(evt);
    pending = { k: dragging.k, x, y };
    ending = true;
    dragging = null;
    cursor.setAttribute("visibility", "hidden");
    delete root.dataset.dragging;
    flush();
  }
  tileP.svg.addEventListener("pointerup", onUp);
  tileP.svg.addEventListener("pointercancel", onUp);

  model.on("change:geometry", drawMesh);
  model.on("change:mesh", drawMesh);
  model.on("change:show_mesh", drawMesh);
  drawMesh();
  return () => { root.remove(); };
}

export default { render };
