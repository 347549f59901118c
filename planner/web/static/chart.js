// hazfleet live map: the remaining belief's chart (drawn by app.js's render with its
// helpers el, clear and num; loaded before it).
"use strict";

// the remaining belief after each closed round; a round in progress is drawn apart (a
// hollow point on a dashed line): mid-round, new readings may raise it before cleaning
function drawChart(v) {
  const svg = document.getElementById("chart");
  const key = JSON.stringify([v.history, v.history_open]);
  if (svg._sig === key) return;
  svg._sig = key;
  clear(svg);
  const W = 420, H = 170, L = 46, R = 10, T = 10, B = 34;
  el("line", {class: "axis", x1: L, y1: H - B, x2: W - R, y2: H - B}, svg);
  el("line", {class: "axis", x1: L, y1: T, x2: L, y2: H - B}, svg);
  el("text", {x: (L + W - R) / 2, y: H - 4, "text-anchor": "middle"}, svg).textContent = "round";
  el("text", {x: 12, y: (T + H - B) / 2, "text-anchor": "middle",
              transform: `rotate(-90 12 ${(T + H - B) / 2})`}, svg).textContent = "remaining";
  const h = v.history;
  if (!h.length) {
    el("text", {x: (L + W) / 2, y: H / 2, "text-anchor": "middle"}, svg).textContent = "no rounds yet";
    return;
  }
  const r0 = Math.min(...h.map((p) => p[0])), r1 = Math.max(...h.map((p) => p[0]));
  const ymax = Math.max(...h.map((p) => p[1])) || 1;
  const sx = (r) => L + (r1 === r0 ? 0.5 : (r - r0) / (r1 - r0)) * (W - L - R);
  const sy = (y) => H - B - (y / ymax) * (H - T - B);
  const closed = h.filter((p) => p[0] !== v.history_open);
  const open = h.find((p) => p[0] === v.history_open);
  if (closed.length) el("polyline", {class: "closed", points: closed.map((p) => sx(p[0]) + "," + sy(p[1])).join(" ")}, svg);
  for (const p of closed) el("circle", {class: "closed", cx: sx(p[0]), cy: sy(p[1]), r: 2.5, "data-round": p[0]}, svg);
  if (open) {
    const last = closed[closed.length - 1];
    if (last) el("line", {class: "open", x1: sx(last[0]), y1: sy(last[1]), x2: sx(open[0]), y2: sy(open[1])}, svg);
    el("circle", {class: "open", cx: sx(open[0]), cy: sy(open[1]), r: 3.5, "data-round": open[0],
                  "data-open": "true"}, svg);
    const above = sy(open[1]) - 8 > T + 10;
    el("text", {class: "open", x: sx(open[0]) - 6, y: sy(open[1]) + (above ? -8 : 16), "text-anchor": "end"}, svg)
      .textContent = "round " + open[0] + " in progress";
  }
  const ticks = r1 - r0 <= 10 ? h.map((p) => p[0]) : [r0, Math.round((r0 + r1) / 2), r1];
  for (const r of ticks) el("text", {x: sx(r), y: H - B + 14, "text-anchor": "middle"}, svg).textContent = String(r);
  el("text", {x: L - 4, y: sy(ymax) + 4, "text-anchor": "end"}, svg).textContent = num(ymax);
  el("text", {x: L - 4, y: sy(0) + 4, "text-anchor": "end"}, svg).textContent = "0";
}
