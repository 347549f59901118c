// hazfleet live map: the operator's controls. They exist on the page only when the
// server says this monitor may control (v.controls.enabled: an operator's credentials
// the planner confirmed); a viewer's page has none. Each command is confirmed in a
// dialog before it is sent (POST /control, which sends what `hazfleet control` sends)
// and the planner's acknowledgement is shown (#control-status).
"use strict";

const Controls = (() => {
  let panel = null;
  let vehicles = [];
  let state = {round: null, ended: false};

  function node(tag, attrs, text) {
    const n = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) n.setAttribute(k, v);
    if (text !== undefined) n.textContent = text;
    return n;
  }

  function describe(action, vehicle) {
    const round = state.round === null ? "the round in progress" : "round " + state.round;
    switch (action) {
      case "pause": return ["Pause the mission?", `It holds once ${round} ends; nothing new is planned until you resume.`];
      case "resume": return vehicle
        ? [`Plan ${vehicle} again?`, `${vehicle} is planned again from the next round.`]
        : ["Resume the mission?", "It goes on with the next round."];
      case "recall": return [`Recall ${vehicle}?`, `${vehicle} is sent home now and not planned again until you resume it.`];
      case "recall_all": return [`Recall all ${vehicles.length} vehicles?`,
        `Each one is sent home now (one recall each) and none is planned again until resumed. The mission itself goes on.`];
      case "abort": return ["Abort the mission?", "Every vehicle is recalled home and the mission ends. It cannot be resumed."];
    }
    return [action, ""];
  }

  function label(action, vehicle) {
    return {recall_all: "recall all"}[action] || (action + (vehicle ? " " + vehicle : ""));
  }

  function show(stateName, text) {
    const status = document.getElementById("control-status");
    status.setAttribute("data-state", stateName);
    status.textContent = text;
  }

  function ask(action, vehicle) {
    const dialog = document.getElementById("confirm");
    const [title, body] = describe(action, vehicle);
    dialog.querySelector("h3").textContent = title;
    dialog.querySelector("p").textContent = body;
    const go = dialog.querySelector("[data-confirm]");
    go.textContent = label(action, vehicle);
    go.className = action === "abort" || action === "recall_all" ? "danger" : "";
    dialog.setAttribute("data-action", action);
    dialog.onclose = () => {
      if (dialog.returnValue === "confirm") send(action, vehicle);
      else show("cancelled", label(action, vehicle) + ": cancelled, nothing sent");
    };
    dialog.returnValue = "";
    // until the dialog's close is handled, the status is this question's, not the last answer's
    show("asking", label(action, vehicle) + ": waiting for confirmation");
    dialog.showModal();
  }

  async function send(action, vehicle) {
    const what = label(action, vehicle);
    show("sending", what + ": sending...");
    let answer;
    try {
      const response = await fetch("/control", {
        method: "POST", headers: {"Content-Type": "application/json"},
        body: JSON.stringify({action: action, vehicle: vehicle || null})});
      answer = await response.json();
    } catch (error) {
      show("error", what + ": no answer from the monitor (" + error + ")");
      return;
    }
    const at = new Date().toTimeString().substring(0, 8);
    if (answer.accepted) {
      const n = (answer.acks || []).length;
      show("accepted", `${what}: accepted by the planner${n > 1 ? " (" + n + " recalls)" : ""} at ${at}`);
    } else {
      show("refused", `${what}: not accepted at ${at}: ${answer.reason || "no reason given"}`);
    }
  }

  function button(action, text, cls) {
    const b = node("button", {type: "button", "data-control": action}, text);
    if (cls) b.className = cls;
    b.addEventListener("click", () => {
      const needsVehicle = action === "recall" || action === "resume-vehicle";
      const vehicle = needsVehicle ? document.getElementById("control-vehicle").value : null;
      if (needsVehicle && !vehicle) { show("refused", "pick a vehicle first"); return; }
      ask(action === "resume-vehicle" ? "resume" : action, vehicle);
    });
    return b;
  }

  function build() {
    panel = node("section", {id: "controls"});
    panel.appendChild(node("h2", {}, "operator"));
    const mission = node("div", {class: "control-row"});
    mission.append(button("pause", "pause"), button("resume", "resume"),
                   button("recall_all", "recall all", "danger"), button("abort", "abort", "danger"));
    const one = node("div", {class: "control-row"});
    one.append(node("label", {for: "control-vehicle"}, "vehicle"), node("select", {id: "control-vehicle"}),
               button("recall", "recall"), button("resume-vehicle", "plan again"));
    panel.append(mission, one, node("div", {id: "control-status", "data-state": "idle"}, ""));
    const dialog = node("dialog", {id: "confirm"});
    const form = node("form", {method: "dialog"});
    form.append(node("h3"), node("p"));
    const row = node("div", {class: "control-row"});
    row.append(node("button", {value: "confirm", "data-confirm": ""}, "confirm"),
               node("button", {value: "cancel", "data-cancel": ""}, "cancel"));
    form.appendChild(row);
    dialog.appendChild(form);
    panel.appendChild(dialog);
    document.getElementById("controls-slot").appendChild(panel);
  }

  function fillVehicles(names) {
    const select = document.getElementById("control-vehicle");
    if (select._sig === names.join(",")) return;
    select._sig = names.join(",");
    const keep = select.value;
    while (select.firstChild) select.removeChild(select.firstChild);
    select.appendChild(node("option", {value: ""}, "-"));
    for (const name of names) select.appendChild(node("option", {value: name}, name));
    select.value = names.includes(keep) ? keep : "";
  }

  // the server's view: show, refresh or take away the controls
  function update(v) {
    const c = v.controls || {enabled: false, note: ""};
    const note = document.getElementById("access-note");
    if (note.textContent !== c.note) note.textContent = c.note || "";
    note.className = c.enabled ? "operator" : "viewer";
    if (!c.enabled) {
      if (panel) { panel.remove(); panel = null; }
      return;
    }
    if (!panel) build();
    vehicles = v.vehicles.map((veh) => veh.name);
    state = {round: v.round ? v.round.round : null, ended: !!v.ended};
    fillVehicles(vehicles);
    for (const b of panel.querySelectorAll("[data-control]")) b.disabled = state.ended;
  }

  // a vehicle picked on the map or in the table is the one the vehicle buttons act on
  function select(name) {
    const select = document.getElementById("control-vehicle");
    if (select && name && vehicles.includes(name)) select.value = name;
  }

  return {update: update, select: select};
})();
