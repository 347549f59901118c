// hazfleet live map: plain JavaScript drawing SVG; no library, nothing fetched but this
// server's /events and /state (and the --tiles server's tiles, when one is given).
// Every position arrives already projected (planner/web/view.py, AreaProjection.to_screen
// on the 1000 x 1000 view box): this page draws the numbers it is given.
"use strict";

const NS = "http://www.w3.org/2000/svg";

function el(tag, attrs, parent) {
  const node = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v !== null && v !== undefined) node.setAttribute(k, String(v));
  }
  if (parent) parent.appendChild(node);
  return node;
}

function html(tag, text, cls) {
  const node = document.createElement(tag);
  if (text !== undefined && text !== null) node.textContent = String(text);
  if (cls) node.className = cls;
  return node;
}

function clear(node) { while (node.firstChild) node.removeChild(node.firstChild); }

function num(x, digits) {
  if (x === null || x === undefined) return "-";
  const d = digits === undefined ? (Math.abs(x) >= 10 ? 1 : 2) : digits;
  return Number(x).toFixed(d);
}

function clock(t) {
  if (t > 1e8) return new Date(t * 1000).toISOString().substring(11, 19);
  return num(t, 1) + " s";
}

function drawHeader(v) {
  document.getElementById("mission").textContent = v.mission;
  const r = v.round;
  document.getElementById("round").textContent = r ? String(r.round) : "-";
  document.getElementById("total").textContent = r && r.total_rounds ? " / " + r.total_rounds : "";
  document.getElementById("phase").textContent = r ? r.phase : "-";
  document.getElementById("remaining").textContent = num(v.remaining);
  const resolved = v.sites.filter((s) => s.resolved).length;
  document.getElementById("resolved").textContent = v.sites.length ? resolved + " / " + v.sites.length : "-";
  const alive = {true: "alive", false: "gone", null: "unknown"}[v.planner_alive];
  document.getElementById("planner").textContent = alive === undefined ? "unknown" : alive;
  document.getElementById("connection").textContent = v.connection || "";
}

function drawMap(v) {
  const area = v.area;
  document.getElementById("waiting").style.display = area ? "none" : "";
  for (const id of ["tiles", "grid", "ground", "routes", "sites", "home", "vehicles", "scale"]) {
    clear(document.getElementById(id));
  }
  if (!area) return;
  const sq = area.square;
  const square = document.getElementById("area-square");
  square.setAttribute("x", sq.x); square.setAttribute("y", sq.y);
  square.setAttribute("width", sq.w); square.setAttribute("height", sq.h);
  document.getElementById("area-bg").style.fill = area.tiles.length ? "#ddd" : "";
  const tiles = document.getElementById("tiles");
  for (const t of area.tiles) {
    el("image", {href: t.url, x: t.x, y: t.y, width: t.w, height: t.h,
                 preserveAspectRatio: "none", "data-tile": t.z}, tiles);
  }
  // grid lines every scale-bar length, from home (the projection is linear in km)
  const grid = document.getElementById("grid");
  const step = area.scale.px;
  if (step > 20) {
    for (let x = area.home.x % step; x < v.canvas; x += step) el("line", {x1: x, y1: 0, x2: x, y2: v.canvas}, grid);
    for (let y = area.home.y % step; y < v.canvas; y += step) el("line", {x1: 0, y1: y, x2: v.canvas, y2: y}, grid);
  }
  // the team's ground: the operating area, its no-go zones, the rally points
  const ground = document.getElementById("ground");
  const poly = (pts) => pts.map((p) => p.join(",")).join(" ");
  if (area.boundary) el("polygon", {points: poly(area.boundary), class: "boundary", "data-boundary": "area"}, ground);
  for (const z of area.zones || []) {
    const g = el("polygon", {points: poly(z.points), class: "zone", "data-zone": z.name}, ground);
    el("title", {}, g).textContent = "no-go " + z.name;
  }
  for (const [i, p] of (area.rally || []).entries()) {
    const g = el("g", {class: "rally", "data-rally": i, transform: `translate(${p.x},${p.y})`}, ground);
    el("path", {d: "M0,-11 L10,0 L0,11 L-10,0 Z"}, g);
    el("text", {x: 0, y: 4, "text-anchor": "middle"}, g).textContent = "R";
    el("title", {}, g).textContent = "rally point " + (i + 1);
  }
  const routes = document.getElementById("routes");
  for (const r of v.routes) {
    if (r.points.length < 2) continue;
    el("polyline", {points: r.points.map((p) => p.join(",")).join(" "),
                    class: "route " + r.phase + (r.current ? "" : " old"),
                    "data-route": r.vehicle, "data-phase": r.phase,
                    "data-detour": r.detour ? "true" : "false",
                    "marker-mid": "url(#arrow-" + r.phase + ")"}, routes);
  }
  const sites = document.getElementById("sites");
  for (const s of v.sites) {
    const g = el("g", {class: "site" + (s.resolved ? " resolved" : ""), "data-site": s.id,
                       "data-mu": s.mu === null ? "" : s.mu, "data-sigma": s.sigma === null ? "" : s.sigma,
                       "data-resolved": s.resolved ? "true" : "false",
                       "data-x": s.x, "data-y": s.y}, sites);
    el("circle", {class: "ring", cx: s.x, cy: s.y, r: s.ring}, g);
    el("circle", {class: "dot", cx: s.x, cy: s.y, r: s.r, fill: s.colour}, g);
    if (s.resolved) el("path", {class: "tick", d: `M${s.x - 6},${s.y} l4,5 l8,-11`}, g);
    const label = el("text", {x: s.x + s.r + 2, y: s.y - s.r + 2}, g);
    label.textContent = s.name ? s.name : String(s.id);
    if (s.name) g.setAttribute("data-name", s.name);
    const title = el("title", {}, g);
    title.textContent = `site ${s.id}${s.name ? " (" + s.name + ")" : ""}: mean ${num(s.mu, 3)}, sigma ${num(s.sigma, 3)}` +
      (s.resolved ? " (resolved)" : "");
  }
  const home = document.getElementById("home");
  el("rect", {class: "home", x: area.home.x - 11, y: area.home.y - 11, width: 22, height: 22}, home);
  el("text", {x: area.home.x + 14, y: area.home.y + 24}, home).textContent = "home";
  const vehicles = document.getElementById("vehicles");
  const stacked = {};
  v.vehicles.forEach((veh, i) => {
    const placed = veh.x !== null && veh.x !== undefined;
    const x = placed ? veh.x : area.home.x - 40;
    const y = placed ? veh.y : area.home.y + 30 * (i - v.vehicles.length / 2);
    const g = el("g", {class: "vehicle " + (veh.kind || "") + (veh.status === "lost" ? " lost" : ""),
                       "data-vehicle": veh.name, "data-placed": placed ? "true" : "false",
                       "data-heading": veh.heading === null ? "" : veh.heading,
                       transform: `translate(${x},${y})`}, vehicles);
    if (veh.heading !== null && veh.heading !== undefined) {
      el("path", {d: "M0,-17 L11,12 L0,6 L-11,12 Z", transform: `rotate(${veh.heading})`}, g);
    } else {
      el("path", {d: "M-10,0 A10,10 0 1,0 10,0 A10,10 0 1,0 -10,0 Z"}, g);
    }
    // vehicles on one spot (at home, most often) stack their labels
    const key = Math.round(x / 12) + "," + Math.round(y / 12);
    const below = stacked[key] || 0;
    stacked[key] = below + 1;
    el("text", {x: 14, y: -10 + 17 * below}, g).textContent = veh.name;
  });
  const scale = document.getElementById("scale");
  const y0 = v.canvas - 24;
  el("line", {x1: 30, y1: y0, x2: 30 + area.scale.px, y2: y0}, scale);
  el("line", {x1: 30, y1: y0 - 8, x2: 30, y2: y0 + 8}, scale);
  el("line", {x1: 30 + area.scale.px, y1: y0 - 8, x2: 30 + area.scale.px, y2: y0 + 8}, scale);
  el("text", {x: 36, y: y0 - 10}, scale).textContent = area.scale.label + "  (north up)";
  const maxMu = Math.max(0, ...v.sites.map((s) => s.mu || 0));
  document.getElementById("mu-scale").textContent = num(v.mu_scale || maxMu);
}

function drawVehicles(v) {
  const body = document.querySelector("#vehicles-table tbody");
  clear(body);
  for (const veh of v.vehicles) {
    const tr = document.createElement("tr");
    tr.setAttribute("data-row", veh.name);
    tr.appendChild(html("td", veh.name + (veh.kind ? " (" + veh.kind + ")" : "")));
    const link = veh.link === null || veh.link === undefined ? "-" : (veh.link ? "up" : "lost");
    tr.appendChild(html("td", link, "link-" + link));
    tr.appendChild(html("td", veh.status || "-", "status-" + (veh.status || "none")));
    tr.appendChild(html("td", veh.task || "", "task"));
    const cell = html("td");
    const bar = html("span", null, "bar");
    const fill = html("span");
    fill.style.width = Math.round(100 * (veh.progress || 0)) + "%";
    bar.appendChild(fill);
    cell.appendChild(bar);
    cell.appendChild(document.createTextNode(veh.total ? veh.reached + "/" + veh.total : ""));
    tr.appendChild(cell);
    tr.appendChild(html("td", (veh.battery === null || veh.battery === undefined ? "-" : Math.round(veh.battery) + "%") + (veh.pack ? " " + veh.pack : "")));
    body.appendChild(tr);
  }
}

function drawChart(v) {
  const svg = document.getElementById("chart");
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
  el("polyline", {points: h.map((p) => sx(p[0]) + "," + sy(p[1])).join(" ")}, svg);
  for (const p of h) el("circle", {cx: sx(p[0]), cy: sy(p[1]), r: 2.5}, svg);
  const ticks = r1 - r0 <= 10 ? h.map((p) => p[0]) : [r0, Math.round((r0 + r1) / 2), r1];
  for (const r of ticks) el("text", {x: sx(r), y: H - B + 14, "text-anchor": "middle"}, svg).textContent = String(r);
  el("text", {x: L - 4, y: sy(ymax) + 4, "text-anchor": "end"}, svg).textContent = num(ymax);
  el("text", {x: L - 4, y: sy(0) + 4, "text-anchor": "end"}, svg).textContent = "0";
}

function drawEvents(v) {
  const list = document.getElementById("events");
  clear(list);
  for (const e of v.events.slice().reverse()) {
    const li = html("li", null, e.level);
    li.appendChild(html("span", clock(e.time) + (e.round === null ? "" : " r" + e.round), "meta"));
    li.appendChild(html("span", e.kind, "kind"));
    li.appendChild(document.createTextNode((e.vehicle ? e.vehicle + ": " : "") + e.message));
    list.appendChild(li);
  }
}

function render(v) {
  drawHeader(v);
  drawMap(v);
  drawVehicles(v);
  drawChart(v);
  drawEvents(v);
  document.body.setAttribute("data-seq", String(v.seq));
}

let lastSeq = -1;
function take(v) { lastSeq = v.seq; render(v); }

fetch("/state").then((r) => r.json()).then((v) => { if (lastSeq < 0) take(v); }).catch(() => {});
const source = new EventSource("/events");
source.addEventListener("state", (event) => take(JSON.parse(event.data)));
