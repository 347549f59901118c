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
// Children without a data-key (a table's head, a group's summary row) stay first.
function patchChildren(parent, items, keyOf, create, update, sig) {
  const have = new Map();
  for (const child of Array.from(parent.children)) {
    if (child.hasAttribute("data-key")) have.set(child.getAttribute("data-key"), child);
  }
  const nodes = [];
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
    nodes.push(node);
  }
  for (const gone of have.values()) gone.remove();
  const keyed = (n) => { while (n && !n.hasAttribute("data-key")) n = n.nextElementSibling; return n; };
  let at = keyed(parent.firstElementChild);
  for (const node of nodes) {
    if (node === at) at = keyed(at.nextElementSibling);
    else parent.insertBefore(node, at);
  }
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
  const planner = document.getElementById("planner");
  setText(planner, v.planner_label || "unknown");
  planner.className = "planner-" + (v.planner_label || "unknown");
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

// the scale bar for what is shown: the longest round length within a quarter of it
function scaleFor(area, box) {
  const fits = (area.scale_steps || []).filter((s) => s.px <= box.w / 4);
  return fits.length ? fits[fits.length - 1] : area.scale;
}

// grid lines every scale-bar length, from home (the projection is linear in km), over
// what is shown
function drawGrid(area, box) {
  const grid = document.getElementById("grid");
  const step = scaleFor(area, box).px;
  const key = [step, area.home.x, area.home.y, box.x, box.y, box.w].join(",");
  if (grid._sig === key) return;
  grid._sig = key;
  clear(grid);
  if (step * 1000 / box.w <= 20) return;
  const x0 = area.home.x + Math.floor((box.x - area.home.x) / step) * step;
  const y0 = area.home.y + Math.floor((box.y - area.home.y) / step) * step;
  for (let x = x0; x <= box.x + box.w; x += step) el("line", {x1: x, y1: box.y, x2: x, y2: box.y + box.w}, grid);
  for (let y = y0; y <= box.y + box.w; y += step) el("line", {x1: box.x, y1: y, x2: box.x + box.w, y2: y}, grid);
}

// the team's ground: the operating area, its no-go zones, the rally points (redrawn
// only when they change, which is once a mission)
function drawGround(area) {
  const ground = document.getElementById("ground");
  const key = JSON.stringify([area.boundary || null, area.zones || [], area.rally || []]);
  if (ground._sig === key) return;
  ground._sig = key;
  clear(ground);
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
}

function drawRoutes(routes) {
  patchChildren(document.getElementById("routes"), routes.filter((r) => r.points.length >= 2),
    (r) => r.vehicle, () => el("polyline", {}),
    (node, r) => setAttrs(node, {
      points: r.points.map((p) => p.join(",")).join(" "),
      class: "route " + r.phase + (r.current ? "" : " old"),
      stroke: r.colour, "stroke-dasharray": r.dasharray,
      "data-route": r.vehicle, "data-phase": r.phase,
      "data-detour": r.detour ? "true" : "false",
      "marker-mid": "url(#arrow-" + r.phase + ")"}));
}

function makeSite() {
  const g = el("g", {});
  el("circle", {class: "ring"}, g);
  el("circle", {class: "dot"}, g);
  el("path", {class: "tick"}, g);
  el("text", {dx: "0.85em", dy: "-0.55em"}, g);
  el("title", {}, g);
  return g;
}

function updateSite(g, s) {
  setAttrs(g, {class: "site" + (s.resolved ? " resolved" : ""), "data-site": s.id,
               "data-mu": s.mu === null ? "" : s.mu, "data-sigma": s.sigma === null ? "" : s.sigma,
               "data-resolved": s.resolved ? "true" : "false", "data-x": s.x, "data-y": s.y,
               "data-name": s.name || null});
  const [ring, dot, tick, label, title] = g.children;
  setAttrs(ring, {cx: s.x, cy: s.y, r: s.ring});
  setAttrs(dot, {cx: s.x, cy: s.y, r: s.r, fill: s.colour});
  setAttrs(tick, {d: s.resolved ? `M${s.x - 6},${s.y} l4,5 l8,-11` : null});
  setAttrs(label, {x: s.x, y: s.y});
  setText(label, s.name ? s.name : s.id);
  setText(title, `site ${s.id}${s.name ? " (" + s.name + ")" : ""}: mean ${num(s.mu, 3)}, sigma ${num(s.sigma, 3)}` +
    (s.resolved ? " (resolved)" : ""));
}

function drawSites(sites) {
  patchChildren(document.getElementById("sites"), sites, (s) => s.id, makeSite, updateSite);
}

// home, and the vehicles there as one count (their markers stay, unlabelled, beneath)
function drawHome(area, cluster) {
  const home = document.getElementById("home");
  if (!home.firstChild) {
    const glyph = el("g", {class: "glyph"}, home);
    el("rect", {class: "home", x: -11, y: -11, width: 22, height: 22}, glyph);
    el("text", {x: 15, y: 5}, glyph).textContent = "home";
    el("text", {class: "count", x: 15, y: 24}, glyph);
    el("title", {}, home);
  }
  setAttrs(home, {transform: `translate(${area.home.x},${area.home.y})`,
                  "data-home-count": cluster.count});
  const kinds = Object.entries(cluster.by_kind || {}).filter(([, n]) => n > 0)
    .map(([k, n]) => n + " " + k.toUpperCase());
  setText(home.querySelector(".count"), cluster.count ? kinds.join(", ") || String(cluster.count) : "");
  setText(home.querySelector("title"), cluster.count
    ? `at home: ${cluster.names.join(", ")}` : "home: no vehicle here");
}

const DISC = "M-10,0 A10,10 0 1,0 10,0 A10,10 0 1,0 -10,0 Z";
const ARROW = "M0,-17 L11,12 L0,6 L-11,12 Z";

// where each vehicle marker goes: its position (at home when it has none yet); vehicles
// out on one spot stack their labels (those at home are counted there instead)
function placeVehicles(vehicles, area) {
  const stacked = {};
  return vehicles.map((veh) => {
    const placed = veh.x !== null && veh.x !== undefined;
    const x = placed ? veh.x : area.home.x;
    const y = placed ? veh.y : area.home.y;
    let below = 0;
    if (!veh.at_home) {
      const key = Math.round(x / 12) + "," + Math.round(y / 12);
      below = stacked[key] || 0;
      stacked[key] = below + 1;
    }
    return {veh: veh, placed: placed, x: x, y: y, below: below};
  });
}

function makeVehicle() {
  const g = el("g", {});
  const glyph = el("g", {class: "glyph"}, g);
  el("path", {}, glyph);
  el("text", {x: 14}, glyph);
  el("title", {}, g);
  return g;
}

function updateVehicle(g, p) {
  const veh = p.veh;
  const heading = veh.heading !== null && veh.heading !== undefined;
  setAttrs(g, {class: "vehicle " + (veh.kind || "") + (veh.status === "lost" ? " lost" : "") +
                      (veh.at_home ? " at-home" : ""),
               "data-vehicle": veh.name, "data-placed": p.placed ? "true" : "false",
               "data-heading": heading ? veh.heading : "", "data-at-home": veh.at_home ? "true" : "false",
               transform: `translate(${p.x},${p.y})`});
  const [glyph, title] = g.children;
  const [shape, label] = glyph.children;
  setAttrs(shape, {d: heading ? ARROW : DISC, transform: heading ? `rotate(${veh.heading})` : null});
  setAttrs(label, {y: -10 + 17 * p.below});
  setText(label, veh.name);
  setText(title, `${veh.name}: ${veh.status || "-"}${veh.task ? ", " + veh.task : ""}`);
}

function drawVehicleMarkers(vehicles, area) {
  patchChildren(document.getElementById("vehicles"), placeVehicles(vehicles, area),
    (p) => p.veh.name, makeVehicle, updateVehicle,
    (p) => [p.veh.name, p.veh.kind, p.veh.status, p.veh.task, p.veh.heading, p.veh.at_home,
            p.placed, p.x, p.y, p.below].join("|"));
}

// the scale bar in the view's lower left corner, for what is shown
function drawScale(area, box) {
  const scale = document.getElementById("scale");
  const bar = scaleFor(area, box);
  const key = [bar.px, box.x, box.y, box.w].join(",");
  if (scale._sig === key) return;
  scale._sig = key;
  clear(scale);
  const k = box.w / 1000;
  const x0 = box.x + 30 * k, y0 = box.y + box.w - 24 * k, t = 8 * k;
  el("line", {x1: x0, y1: y0, x2: x0 + bar.px, y2: y0}, scale);
  el("line", {x1: x0, y1: y0 - t, x2: x0, y2: y0 + t}, scale);
  el("line", {x1: x0 + bar.px, y1: y0 - t, x2: x0 + bar.px, y2: y0 + t}, scale);
  el("text", {x: x0 + 6 * k, y: y0 - 10 * k}, scale).textContent = bar.label + "  (north up)";
}

// what depends on the zoom: the grid, the scale bar, whether site numbers show
function drawForZoom(v) {
  if (!v || !v.area) return;
  const box = Zoom.box();
  drawGrid(v.area, box);
  drawScale(v.area, box);
  document.getElementById("map").classList.toggle("labels", Zoom.zoom() >= (v.label_zoom || 1));
  // arrow heads keep their size on the screen, smaller where sites are too dense for
  // their numbers (they would pile up like them)
  const m = 5 * box.w / 1000 / Math.max(1, (v.label_zoom || 1) / Zoom.zoom());
  for (const id of ["arrow-sensing", "arrow-cleaning"]) {
    setAttrs(document.getElementById(id), {markerWidth: m, markerHeight: m});
  }
}

function drawLegend(styles) {
  for (const [phase, st] of Object.entries(styles || {})) {
    const line = document.getElementById("legend-" + phase);
    if (line) setAttrs(line, {stroke: st.colour, "stroke-dasharray": st.dasharray});
    for (const path of document.querySelectorAll(".arrow-" + phase)) setAttrs(path, {fill: st.colour});
  }
}

function drawMap(v) {
  const area = v.area;
  document.getElementById("waiting").style.display = area ? "none" : "";
  if (!area) {
    for (const id of ["tiles", "grid", "ground", "routes", "sites", "home", "vehicles", "scale"]) {
      const layer = document.getElementById(id);
      clear(layer);
      layer._sig = undefined;
    }
    return;
  }
  Zoom.setCanvas(v.canvas);
  drawArea(area);
  drawGround(area);
  drawRoutes(v.routes);
  drawSites(v.sites);
  drawVehicleMarkers(v.vehicles, area);
  drawHome(area, v.home_cluster || {count: 0, names: []});
  drawForZoom(v);
  drawLegend(v.route_styles);
  const maxMu = Math.max(0, ...v.sites.map((s) => s.mu || 0));
  setText(document.getElementById("mu-scale"), num(v.mu_scale || maxMu));
}

// -- picking out one vehicle: its route highlighted, the rest dimmed

let selected = null;

function select(name) {
  selected = selected === name ? null : name;
  showSelection();
  if (selected) Controls.select(selected);
}

function showSelection() {
  const map = document.getElementById("map");
  const here = selected !== null &&
    document.querySelector(`[data-vehicle="${CSS.escape(selected)}"], [data-row="${CSS.escape(selected)}"]`);
  if (!here) selected = null;
  map.classList.toggle("selecting", selected !== null);
  for (const node of document.querySelectorAll("[data-route], [data-vehicle], [data-row]")) {
    const name = node.getAttribute("data-route") || node.getAttribute("data-vehicle") ||
      node.getAttribute("data-row");
    if (name === selected) node.setAttribute("data-selected", "true");
    else if (node.hasAttribute("data-selected")) node.removeAttribute("data-selected");
  }
}

document.getElementById("vehicles").addEventListener("click", (e) => {
  const g = e.target.closest("[data-vehicle]");
  if (g) { e.stopPropagation(); select(g.getAttribute("data-vehicle")); }
});
document.getElementById("routes").addEventListener("click", (e) => {
  const r = e.target.closest("[data-route]");
  if (r) { e.stopPropagation(); select(r.getAttribute("data-route")); }
});
document.getElementById("map").addEventListener("click", () => { if (selected) select(selected); });
document.getElementById("vehicles-table").addEventListener("click", (e) => {
  const tr = e.target.closest("[data-row]");
  if (tr) select(tr.getAttribute("data-row"));
  const head = e.target.closest("tr.summary");
  if (head) head.parentNode.classList.toggle("folded");
});
document.addEventListener("keydown", (e) => { if (e.key === "Escape" && selected) select(selected); });

// -- the side panel: the fleet by kind, a summary row each, naturally sorted

function makeVehicleRow() {
  const tr = document.createElement("tr");
  for (const cls of ["", "", "", "task", "", ""]) tr.appendChild(html("td", null, cls || null));
  const bar = html("span", null, "bar");
  bar.appendChild(html("span"));
  tr.children[4].appendChild(bar);
  tr.children[4].appendChild(document.createTextNode(""));
  return tr;
}

function battery(b) { return b === null || b === undefined ? "-" : Math.round(b) + "%"; }

function updateVehicleRow(tr, veh) {
  tr.setAttribute("data-row", veh.name);
  const [name, link, status, task, progress, batt] = tr.children;
  setText(name, veh.name);
  const up = veh.link_label || "-";
  setText(link, up);
  link.className = "link-" + up;
  setText(status, veh.status || "-");
  status.className = "status-" + (veh.status || "none");
  setText(task, veh.task || "");
  progress.firstChild.firstChild.style.width = Math.round(100 * (veh.progress || 0)) + "%";
  progress.lastChild.textContent = veh.total ? veh.reached + "/" + veh.total : "";
  setText(batt, battery(veh.battery) + (veh.pack ? " " + veh.pack : ""));
}

const KIND_NAMES = {uav: "UAVs", ugv: "UGVs"};

function makeGroup() {
  const body = document.createElement("tbody");
  const head = html("tr", null, "summary");
  head.appendChild(html("td"));
  head.firstChild.colSpan = 6;
  body.appendChild(head);
  return body;
}

function updateGroup(body, group) {
  const kind = group.summary.kind;
  body.setAttribute("data-kind", kind || "other");
  const sum = group.summary;
  const parts = [`${KIND_NAMES[kind] || "other vehicles"}: ${sum.count}`];
  for (const [status, n] of Object.entries(sum.by_status).sort((a, b) => b[1] - a[1])) parts.push(`${n} ${status}`);
  parts.push(`${sum.at_home} at home`, `links up ${sum.links_up}/${sum.count}`);
  if (sum.battery_min !== null) {
    parts.push(`battery ${battery(sum.battery_min)} to ${battery(sum.battery_max)}, mean ${battery(sum.battery_mean)}`);
  }
  const head = body.firstChild;
  head.setAttribute("data-summary", kind || "other");
  setText(head.firstChild, parts.join(" \u00b7 "));
  patchChildren(body, group.members, (veh) => veh.name, makeVehicleRow, updateVehicleRow);
}

function drawVehicles(v) {
  const groups = (v.fleet || []).map((summary) => ({
    summary: summary, members: v.vehicles.filter((veh) => veh.kind === summary.kind)}));
  patchChildren(document.getElementById("vehicles-table"), groups, (g) => g.summary.kind || "other",
    makeGroup, updateGroup);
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

let shown = null;

function render(v) {
  shown = v;
  drawHeader(v);
  drawMap(v);
  drawVehicles(v);
  drawChart(v);
  drawEstimates(v);
  drawEvents(v);
  Controls.update(v);
  showSelection();
  document.body.setAttribute("data-seq", String(v.seq));
}

Zoom.onChange(() => drawForZoom(shown));

let lastSeq = -1;
function take(v) { lastSeq = v.seq; render(v); }

fetch("/state").then((r) => r.json()).then((v) => { if (lastSeq < 0) take(v); }).catch(() => {});
const source = new EventSource("/events");
source.addEventListener("state", (event) => take(JSON.parse(event.data)));
