// hazfleet live map: zoom and pan, by moving the SVG's view box (the positions the server
// computed never change). The wheel zooms about the pointer, a drag pans, a double click
// zooms in, the buttons zoom about the centre and reset shows the whole area again.
// Markers keep their size on the screen: the map's CSS scales them by --k (the view
// box's width over the canvas), which this sets. Listeners (Zoom.onChange) hear every
// change, e.g. to redraw the scale bar for what is shown.
"use strict";

const Zoom = (() => {
  const svg = document.getElementById("map");
  const MAX_ZOOM = 32;
  const DRAG_PX = 4;  // a press that moves less than this is a click, not a drag
  let canvas = 1000;
  let box = {x: 0, y: 0, w: 1000};
  const listeners = [];

  function zoom() { return canvas / box.w; }

  function apply() {
    svg.setAttribute("viewBox", `${box.x} ${box.y} ${box.w} ${box.w}`);
    svg.style.setProperty("--k", String(box.w / canvas));
    svg.setAttribute("data-zoom", zoom().toFixed(3));
    for (const listen of listeners) listen(box, zoom());
  }

  // keep some of the area in sight: the view's centre stays on the canvas
  function clampPan() {
    box.x = Math.min(Math.max(box.x, -box.w / 2), canvas - box.w / 2);
    box.y = Math.min(Math.max(box.y, -box.w / 2), canvas - box.w / 2);
  }

  // zoom by `factor` about (cx, cy) in view-box units
  function zoomAt(factor, cx, cy) {
    const w = Math.min(canvas, Math.max(canvas / MAX_ZOOM, box.w / factor));
    if (w === box.w) return;
    box.x = cx - (cx - box.x) * (w / box.w);
    box.y = cy - (cy - box.y) * (w / box.w);
    box.w = w;
    if (w === canvas) { box.x = 0; box.y = 0; }
    clampPan();
    apply();
  }

  function toViewBox(clientX, clientY) {
    const ctm = svg.getScreenCTM();
    if (!ctm) return {x: box.x + box.w / 2, y: box.y + box.w / 2};
    const p = new DOMPoint(clientX, clientY).matrixTransform(ctm.inverse());
    return {x: p.x, y: p.y};
  }

  function reset() { box = {x: 0, y: 0, w: canvas}; apply(); }

  function setCanvas(size) {
    if (size === canvas) return;
    canvas = size;
    reset();
  }

  svg.addEventListener("wheel", (e) => {
    e.preventDefault();
    const p = toViewBox(e.clientX, e.clientY);
    const notches = e.deltaMode === 1 ? e.deltaY / 3 : e.deltaY / 100;
    zoomAt(Math.pow(1.25, -notches), p.x, p.y);
  }, {passive: false});

  let press = null;  // {id, x, y, box, dragging}
  let dragged = false;
  svg.addEventListener("pointerdown", (e) => {
    if (e.button !== 0) return;
    press = {id: e.pointerId, x: e.clientX, y: e.clientY, box: {...box}, dragging: false};
    dragged = false;
  });
  svg.addEventListener("pointermove", (e) => {
    if (!press || e.pointerId !== press.id) return;
    const dx = e.clientX - press.x, dy = e.clientY - press.y;
    if (!press.dragging) {
      if (Math.hypot(dx, dy) < DRAG_PX) return;
      press.dragging = true;
      svg.setPointerCapture(e.pointerId);
      svg.classList.add("panning");
    }
    const ctm = svg.getScreenCTM();
    const scale = ctm ? ctm.a : 1;
    box.x = press.box.x - dx / scale;
    box.y = press.box.y - dy / scale;
    clampPan();
    apply();
  });
  function release(e) {
    if (!press || e.pointerId !== press.id) return;
    dragged = press.dragging;
    if (press.dragging) {
      svg.releasePointerCapture(e.pointerId);
      svg.classList.remove("panning");
    }
    press = null;
  }
  svg.addEventListener("pointerup", release);
  svg.addEventListener("pointercancel", release);
  // a drag's click is not a click on what it ended over
  svg.addEventListener("click", (e) => {
    if (dragged) { e.stopPropagation(); e.preventDefault(); dragged = false; }
  }, true);
  svg.addEventListener("dblclick", (e) => {
    const p = toViewBox(e.clientX, e.clientY);
    zoomAt(2, p.x, p.y);
  });

  document.getElementById("zoom-in").addEventListener("click", () => zoomAt(1.5, box.x + box.w / 2, box.y + box.w / 2));
  document.getElementById("zoom-out").addEventListener("click", () => zoomAt(1 / 1.5, box.x + box.w / 2, box.y + box.w / 2));
  document.getElementById("zoom-reset").addEventListener("click", reset);

  return {
    box: () => ({...box}), zoom: zoom, reset: reset, setCanvas: setCanvas,
    zoomAt: zoomAt, onChange: (listen) => listeners.push(listen),
  };
})();
