// hazfleet live map: the side panel's table of what a learning strategy estimates of the
// world's parameters (drawn by app.js's render with its helpers html, clear and setText;
// loaded before it). Hidden while there are none (a strategy that learns nothing).
"use strict";

// three significant digits, without trailing zeros (0.005, 0.0123, 100)
function sig(x) {
  if (x === null || x === undefined) return "-";
  return String(Number(Number(x).toPrecision(3)));
}

function drawEstimates(v) {
  const panel = document.getElementById("estimates-panel");
  const est = v.estimates;
  const key = JSON.stringify(est);
  if (panel._sig === key) return;
  panel._sig = key;
  panel.hidden = !est || !est.rows.length;
  const body = document.querySelector("#estimates-table tbody");
  clear(body);
  if (panel.hidden) return;
  setText(document.getElementById("estimates-round"), "after round " + est.round);
  for (const row of est.rows) {
    const tr = html("tr");
    tr.setAttribute("data-estimate", row.name);
    tr.appendChild(html("td", row.name));
    tr.appendChild(html("td", sig(row.configured), "configured"));
    tr.appendChild(html("td", sig(row.mean) + " \u00b1 " + sig(row.std), "estimate"));
    body.appendChild(tr);
  }
}
