// hazfleet live map: plain JavaScript drawing SVG; no library, nothing fetched but this
// server's /events and /state (and the --tiles server's tiles, when one is given).
// Every position arrives already projected (planner/web/view.py, AreaProjection.to_screen
// on the 1000 x 1000 view box): this page draws the numbers it is given.
//
// Each update patches what changed: every layer keeps one element per item (a site, a
// vehicle, a route, a tile), found by its key, created once, updated in place when its
// data changed and removed when its item goes. Nothing is re-created on an update.
"use strict";

const NS = "http://www.w3.org/2000/svg";

function el(tag, attrs, parent) {
  const node = document.createElementNS(NS, tag);
  setAttrs(node, attrs);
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

// set the attributes that differ (null or undefined removes one)
function setAttrs(node, attrs) {
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined) {
      if (node.hasAttribute(k)) node.removeAttribute(k);
    } else if (node.getAttribute(k) !== String(v)) {
      node.setAttribute(k, String(v));
    }
  }
}

function setText(node, text) {
  const t = String(text);
  if (node.textContent !== t) node.textContent = t;
}

// One child of `parent` per item, keyed by keyOf(item) (kept in data-key): create(item)
// makes a missing one, update(node, item) runs only when sig(item) changed since the
// node last showed it; children whose item went are removed; the order follows `items`.
function patchChildren(parent, items, keyOf, create, update, sig) {
  const have = new Map();
  for (const child of Array.from(parent.children)) have.set(child.getAttribute("data-key"), child);
  let at = parent.firstElementChild;
  for (const item of items) {
    const key = String(keyOf(item));
    let node = have.get(key);
    if (node === undefined) {
      node = create(item);
      node.setAttribute("data-key", key);
    }
    have.delete(key);
    const s = sig ? sig(item) : JSON.stringify(item);
    if (node._sig !== s) {
      update(node, item);
      node._sig = s;
    }
    if (node !== at) parent.insertBefore(node, at);
    else at = at.nextElementSibling;
  }
  for (const gone of have.values()) gone.remove();
}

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
  setText(document.getElementById("mission"), v.mission);
  const r = v.round;
  setText(document.getElementById("round"), r ? String(r.round) : "-");
  setText(document.getElementById("total"), r && r.total_rounds ? " / " + r.total_rounds : "");
  setText(document.getElementById("phase"), r ? r.phase : "-");
  setText(document.getElementById("remaining"), num(v.remaining));
  const resolved = v.sites.filter((s) => s.resolved).length;
  setText(document.getElementById("resolved"), v.sites.length ? resolved + " / " + v.sites.length : "-");
  const alive = {true: "alive", false: "gone", null: "unknown"}[v.planner_alive];
  setText(document.getElementById("planner"), alive === undefined ? "unknown" : alive);
  setText(document.getElementById("connection"), v.connection || "");
}

// -- the map's layers, bottom to top

function drawArea(area) {
  const sq = area.square;
  setAttrs(document.getElementById("area-square"), {x: sq.x, y: sq.y, width: sq.w, height: sq.h});
  document.getElementById("area-bg").style.fill = area.tiles.length ? "#ddd" : "";
  patchChildren(document.getElementById("tiles"), area.tiles, (t) => t.url,
    () => el("image", {preserveAspectRatio: "none"}),
    (node, t) => setAttrs(node, {href: t.url, x: t.x, y: t.y, width: t.w, height: t.h,
                                 "data-tile": t.z}));
}

// grid lines every scale-bar length, from home (the projection is linear in km)
function drawGrid(area, canvas) {
  const grid = document.getElementById("grid");
  const step = area.scale.px;
  const key = [step, area.home.x, area.home.y, canvas].join(",");
  if (grid._sig === key) return;
  grid._sig = key;
  clear(grid);
  if (step <= 20) return;
  for (let x = area.home.x % step; x < canvas; x += step) el("line", {x1: x, y1: 0, x2: x, y2: canvas}, grid);
  for (let y = area.home.y % step; y < canvas; y += step) el("line", {x1: 0, y1: y, x2: canvas, y2: y}, grid);
}

function drawRoutes(routes) {
  patchChildren(document.getElementById("routes"), routes.filter((r) => r.points.length >= 2),
    (r) => r.vehicle, () => el("polyline", {}),
    (node, r) => setAttrs(node, {
      points: r.points.map((p) => p.join(",")).join(" "),
      class: "route " + r.phase + (r.current ? "" : " old"),
      "data-route": r.vehicle, "data-phase": r.phase,
      "marker-mid": "url(#arrow-" + r.phase + ")"}));
}

function makeSite() {
  const g = el("g", {});
  el("circle", {class: "ring"}, g);
  el("circle", {class: "dot"}, g);
  el("path", {class: "tick"}, g);
  el("text", {}, g);
  el("title", {}, g);
  return g;
}

function updateSite(g, s) {
  setAttrs(g, {class: "site" + (s.resolved ? " resolved" : ""), "data-site": s.id,
               "data-mu": s.mu === null ? "" : s.mu, "data-sigma": s.sigma === null ? "" : s.sigma,
               "data-resolved": s.resolved ? "true" : "false", "data-x": s.x, "data-y": s.y});
  const [ring, dot, tick, label, title] = g.children;
  setAttrs(ring, {cx: s.x, cy: s.y, r: s.ring});
  setAttrs(dot, {cx: s.x, cy: s.y, r: s.r, fill: s.colour});
  setAttrs(tick, {d: s.resolved ? `M${s.x - 6},${s.y} l4,5 l8,-11` : null});
  setAttrs(label, {x: s.x + s.r + 2, y: s.y - s.r + 2});
  setText(label, s.id);
  setText(title, `site ${s.id}: mean ${num(s.mu, 3)}, sigma ${num(s.sigma, 3)}` +
    (s.resolved ? " (resolved)" : ""));
}

function drawSites(sites) {
  patchChildren(document.getElementById("sites"), sites, (s) => s.id, makeSite, updateSite);
}

function drawHome(area) {
  const home = document.getElementById("home");
  if (!home.firstChild) {
    el("rect", {class: "home", width: 22, height: 22}, home);
    el("text", {}, home).textContent = "home";
  }
  setAttrs(home.children[0], {x: area.home.x - 11, y: area.home.y - 11});
  setAttrs(home.children[1], {x: area.home.x + 14, y: area.home.y + 24});
}

const DISC = "M-10,0 A10,10 0 1,0 10,0 A10,10 0 1,0 -10,0 Z";
const ARROW = "M0,-17 L11,12 L0,6 L-11,12 Z";

// where each vehicle marker goes: its position, or (not placed yet) a column beside home;
// vehicles on one spot (at home, most often) stack their labels
function placeVehicles(vehicles, area) {
  const stacked = {};
  return vehicles.map((veh, i) => {
    const placed = veh.x !== null && veh.x !== undefined;
    const x = placed ? veh.x : area.home.x - 40;
    const y = placed ? veh.y : area.home.y + 30 * (i - vehicles.length / 2);
    const key = Math.round(x / 12) + "," + Math.round(y / 12);
    const below = stacked[key] || 0;
    stacked[key] = below + 1;
    return {veh: veh, placed: placed, x: x, y: y, below: below};
  });
}

function makeVehicle() {
  const g = el("g", {});
  el("path", {}, g);
  el("text", {x: 14}, g);
  return g;
}

function updateVehicle(g, p) {
  const veh = p.veh;
  const heading = veh.heading !== null && veh.heading !== undefined;
  setAttrs(g, {class: "vehicle " + (veh.kind || "") + (veh.status === "lost" ? " lost" : ""),
               "data-vehicle": veh.name, "data-placed": p.placed ? "true" : "false",
               "data-heading": heading ? veh.heading : "", transform: `translate(${p.x},${p.y})`});
  const [glyph, label] = g.children;
  setAttrs(glyph, {d: heading ? ARROW : DISC, transform: heading ? `rotate(${veh.heading})` : null});
  setAttrs(label, {y: -10 + 17 * p.below});
  setText(label, veh.name);
}

function drawVehicleMarkers(vehicles, area) {
  patchChildren(document.getElementById("vehicles"), placeVehicles(vehicles, area),
    (p) => p.veh.name, makeVehicle, updateVehicle,
    (p) => [p.veh.name, p.veh.kind, p.veh.status, p.veh.heading, p.placed, p.x, p.y, p.below].join("|"));
}

function drawScale(area, canvas) {
  const scale = document.getElementById("scale");
  const key = [area.scale.px, area.scale.label, canvas].join(",");
  if (scale._sig === key) return;
  scale._sig = key;
  clear(scale);
  const y0 = canvas - 24;
  el("line", {x1: 30, y1: y0, x2: 30 + area.scale.px, y2: y0}, scale);
  el("line", {x1: 30, y1: y0 - 8, x2: 30, y2: y0 + 8}, scale);
  el("line", {x1: 30 + area.scale.px, y1: y0 - 8, x2: 30 + area.scale.px, y2: y0 + 8}, scale);
  el("text", {x: 36, y: y0 - 10}, scale).textContent = area.scale.label + "  (north up)";
}

function drawMap(v) {
  const area = v.area;
  document.getElementById("waiting").style.display = area ? "none" : "";
  if (!area) {
    for (const id of ["tiles", "grid", "routes", "sites", "home", "vehicles", "scale"]) {
      const layer = document.getElementById(id);
      clear(layer);
      layer._sig = undefined;
    }
    return;
  }
  drawArea(area);
  drawGrid(area, v.canvas);
  drawRoutes(v.routes);
  drawSites(v.sites);
  drawHome(area);
  drawVehicleMarkers(v.vehicles, area);
  drawScale(area, v.canvas);
  const maxMu = Math.max(0, ...v.sites.map((s) => s.mu || 0));
  setText(document.getElementById("mu-scale"), num(v.mu_scale || maxMu));
}

// -- the side panel

function makeVehicleRow() {
  const tr = document.createElement("tr");
  for (const cls of ["", "", "", "task", "", ""]) tr.appendChild(html("td", null, cls || null));
  const bar = html("span", null, "bar");
  bar.appendChild(html("span"));
  tr.children[4].appendChild(bar);
  tr.children[4].appendChild(document.createTextNode(""));
  return tr;
}

function updateVehicleRow(tr, veh) {
  tr.setAttribute("data-row", veh.name);
  const [name, link, status, task, progress, battery] = tr.children;
  setText(name, veh.name + (veh.kind ? " (" + veh.kind + ")" : ""));
  const up = veh.link === null || veh.link === undefined ? "-" : (veh.link ? "up" : "lost");
  setText(link, up);
  link.className = "link-" + up;
  setText(status, veh.status || "-");
  status.className = "status-" + (veh.status || "none");
  setText(task, veh.task || "");
  progress.firstChild.firstChild.style.width = Math.round(100 * (veh.progress || 0)) + "%";
  progress.lastChild.textContent = veh.total ? veh.reached + "/" + veh.total : "";
  setText(battery, veh.battery === null || veh.battery === undefined ? "-" : Math.round(veh.battery) + "%");
}

function drawVehicles(v) {
  patchChildren(document.querySelector("#vehicles-table tbody"), v.vehicles, (veh) => veh.name,
    makeVehicleRow, updateVehicleRow);
}

function drawChart(v) {
  const svg = document.getElementById("chart");
  const key = JSON.stringify(v.history);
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
  el("polyline", {points: h.map((p) => sx(p[0]) + "," + sy(p[1])).join(" ")}, svg);
  for (const p of h) el("circle", {cx: sx(p[0]), cy: sy(p[1]), r: 2.5}, svg);
  const ticks = r1 - r0 <= 10 ? h.map((p) => p[0]) : [r0, Math.round((r0 + r1) / 2), r1];
  for (const r of ticks) el("text", {x: sx(r), y: H - B + 14, "text-anchor": "middle"}, svg).textContent = String(r);
  el("text", {x: L - 4, y: sy(ymax) + 4, "text-anchor": "end"}, svg).textContent = num(ymax);
  el("text", {x: L - 4, y: sy(0) + 4, "text-anchor": "end"}, svg).textContent = "0";
}

function drawEvents(v) {
  const list = document.getElementById("events");
  const key = JSON.stringify(v.events);
  if (list._sig === key) return;
  list._sig = key;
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
