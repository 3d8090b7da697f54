// mocaplab dashboard page: the WebSocket feed of docs/dashboard.md drawn with uPlot.
// Text from the feed is only ever set with textContent, never as HTML.
"use strict";
(() => {
  const WINDOW_S = 10;            // seconds of curves shown
  const STOPPED_S = 1.5;          // no angles for this long: the feed has stopped
  const COMPONENTS = ["flexion", "abduction", "rotation"];
  const COLOURS = ["#1f6feb", "#d1242f", "#2da44e"];
  const $ = (id) => document.getElementById(id);
  const state = {                 // what the page shows, also read by the tests
    connected: false, lab: null, frames: 0, lastFrame: null, draws: 0,
    trial: null, landmarksDone: new Set(), landmarksOf: null, stopped: false, errors: 0, savedTrial: null,
    scoredTrial: null, gps: null,   // the last saved walk scored against the reference
    protocol: null,               // the daemon's session reply for the subject typed in
  };
  window.mocaplab = state;
  const charts = new Map();       // joint -> {plot, t: [], y: [[], [], []]}
  let lastAngles = performance.now();
  let dirty = false;
  let nextId = 1;
  const params = new URLSearchParams(location.search);
  const token = params.get("token");
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws` +
                           (token ? `?token=${encodeURIComponent(token)}` : ""));

  function text(el, value) { el.textContent = value; }
  const CHART_HEIGHT = 160;
  const sized = new ResizeObserver((entries) => {   // every chart fills its panel's width
    for (const e of entries) {
      const plot = e.target.plot;
      if (plot) plot.setSize({ width: Math.max(200, Math.floor(e.contentRect.width)), height: CHART_HEIGHT });
    }
  });
  function chart(div, opts, data) {
    const plot = new uPlot({ ...opts, width: Math.max(200, div.clientWidth - 8), height: CHART_HEIGHT }, data, div);
    div.plot = plot;
    sized.observe(div);
    return plot;
  }
  function fmt(v) { return v === null || v === undefined ? "-" : v.toFixed(1); }

  function makeCharts(joints) {
    const box = $("charts");
    box.replaceChildren();
    charts.clear();
    for (const joint of joints) {
      const div = document.createElement("div");
      div.className = "chart";
      div.dataset.joint = joint;
      const h = document.createElement("h3");
      text(h, joint);
      div.append(h);
      box.append(div);
      const opts = {
        legend: { show: true },
        cursor: { sync: { key: "live" } },     // one cursor across the charts
        scales: { x: { time: false } },
        axes: [{ label: "s" }, { label: "deg" }],
        series: [{ label: "t" }, ...COMPONENTS.map((c, i) => ({ label: c, stroke: COLOURS[i], width: 1.5 }))],
      };
      const data = { t: [], y: [[], [], []] };
      data.plot = chart(div, opts, [data.t, ...data.y]);
      charts.set(joint, data);
    }
    const body = $("values").tBodies[0];
    body.replaceChildren();
    for (const joint of joints) {
      const tr = document.createElement("tr");
      tr.dataset.joint = joint;
      for (let k = 0; k < 4; k++) tr.append(document.createElement("td"));
      text(tr.cells[0], joint);
      body.append(tr);
    }
  }

  function makeLandmarks(names) {
    const list = $("landmarks");
    list.replaceChildren();
    for (const name of names) {
      const li = document.createElement("li");
      li.dataset.landmark = name;
      const label = document.createElement("span");
      text(label, name);
      const button = document.createElement("button");
      button.type = "button";
      text(button, "Capture");
      button.addEventListener("click", () => send({ cmd: "digitize", subject: $("subject").value.trim(), landmark: name }));
      li.append(label, button);
      list.append(li);
    }
    showLandmarks();
  }

  function showLandmarks() {
    const names = state.lab ? state.lab.landmarks : [];
    for (const li of $("landmarks").children) li.classList.toggle("done", state.landmarksDone.has(li.dataset.landmark));
    const done = [...state.landmarksDone].filter((n) => names.includes(n)).length;
    text($("landmark-progress"), names.length ? `${done} of ${names.length}` + (state.landmarksOf ? ` (${state.landmarksOf})` : "") : "");
  }

  function subject() { return $("subject").value.trim(); }

  function askSession() {            // the daemon's protocol for the subject typed in
    if (/^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$/.test(subject())) send({ cmd: "session", subject: subject() });
  }

  function showProtocol(reply) {
    state.protocol = reply;
    const list = $("protocol");
    list.replaceChildren(...reply.trials.map((t) => {
      const li = document.createElement("li");
      text(li, t.name);
      li.dataset.trial = t.name;
      li.classList.toggle("done", t.done);
      li.classList.toggle("next", t.name === reply.next);
      return li;
    }));
    const done = reply.trials.filter((t) => t.done).length;
    text($("protocol-progress"), reply.trials.length
      ? `${reply.subject}: ${done} of ${reply.trials.length} done` + (reply.next ? `, next ${reply.next}` : ", complete")
      : "the lab lists no protocol");
    $("next").disabled = !reply.next;
  }

  function send(request) {
    if (ws.readyState !== WebSocket.OPEN) return;
    ws.send(JSON.stringify({ type: "control", id: nextId++, request }));
  }

  function onAngles(m) {
    state.frames += 1;
    state.lastFrame = m.frame;
    state.reduced = m.reduced || [];     // bodies posed from fewer markers than they have
    lastAngles = performance.now();
    for (const [joint, values] of Object.entries(m.joints)) {
      const c = charts.get(joint);
      if (!c) continue;
      c.t.push(m.t_device_s);
      values.forEach((v, i) => c.y[i].push(v === null ? null : v));
      while (c.t.length && c.t[0] < m.t_device_s - WINDOW_S) { c.t.shift(); c.y.forEach((y) => y.shift()); }
      const row = $("values").querySelector(`tr[data-joint="${CSS.escape(joint)}"]`);
      if (row) values.forEach((v, i) => text(row.cells[i + 1], fmt(v)));
    }
    dirty = true;
  }

  // One joint's flexion over 0-100 % (of a trial or a cycle) in ``box``, over the population's
  // mean +- SD when ``band`` ({mean, sd}) is given.
  const PERCENT = Array.from({ length: 101 }, (_, k) => k);
  function bandChart(box, joint, label, values, band, axis) {
    const div = document.createElement("div");
    div.className = "chart";
    div.dataset.joint = joint;
    const h = document.createElement("h3");
    text(h, `${joint} flexion`);
    div.append(h);
    box.append(div);
    const series = [{ label: "%" }, { label, stroke: COLOURS[0], width: 2 }];
    const data = [PERCENT, values];
    if (band) {
      const off = (sign) => band.mean.map((v, i) => v === null || band.sd[i] === null ? null : v + sign * band.sd[i]);
      series.push({ label: "mean", stroke: "#555", dash: [6, 4] }, { label: "-SD", stroke: "#aaa" }, { label: "+SD", stroke: "#aaa" });
      data.push(band.mean, off(-1), off(1));
    }
    chart(div, { scales: { x: { time: false } }, axes: [{ label: axis }, { label: "deg" }], series }, data);
  }

  // The last complete cycle of a foot, from its previous strike to this one: each of that
  // side's joints' flexion at 0, 1, ... 100 % (linear between the frames shown), drawn over the
  // population's mean +- SD of the lab's walking trials when the dashboard has --results.
  function sample(c, t) {
    let i = 1;
    while (i < c.t.length && c.t[i] < t) i++;
    if (i >= c.t.length || c.t[i - 1] > t) return null;
    const a = c.y[0][i - 1], b = c.y[0][i];
    if (a === null || b === null) return null;
    const w = (t - c.t[i - 1]) / (c.t[i] - c.t[i - 1] || 1);
    return a + w * (b - a);
  }
  function lastCycle(side, t1) {
    const before = state.strikes.slice(0, -1).filter((k) => k.side === side);
    if (!before.length) return;
    const t0 = before[before.length - 1].t;
    const curves = {};
    for (const [joint, c] of charts.entries()) {
      const ofSide = joint.length > 1 && joint[0] === side && joint[1] === joint[1].toUpperCase();
      if (!ofSide || !c.t.length || c.t[0] > t0) continue;
      curves[joint] = Array.from({ length: 101 }, (_, k) => sample(c, t0 + (t1 - t0) * k / 100));
    }
    if (!Object.keys(curves).length) return;
    state.cycle = { side, t0, t1, curves };
    $("cycle").hidden = false;
    text($("cycle-name"), `${side === "L" ? "left" : "right"} foot, ${(t1 - t0).toFixed(2)} s`);
    const box = $("cycle-charts");
    box.replaceChildren();
    for (const [joint, values] of Object.entries(curves)) {
      bandChart(box, joint, "this cycle", values, state.bands && state.bands.bands[`${joint}_flexion`], "% of cycle");
    }
    text($("cycle-bands"), state.bands ? `beside the ${state.bands.trial_type} population` : "");
  }

  // Foot strikes as the monitor finds them: step time is from one foot's strike to the other's,
  // cadence the steps a minute over the last four steps.
  state.strikes = [];
  function onStrike(m) {
    state.strikes.push({ side: m.side, t: m.t_device_s });
    if (state.strikes.length > 9) state.strikes.shift();
    const steps = [];
    for (let i = 1; i < state.strikes.length; i++) {
      const a = state.strikes[i - 1], b = state.strikes[i];
      if (a.side !== b.side && b.t > a.t) steps.push(b.t - a.t);
    }
    const last = steps.slice(-4);
    state.stepTime = last.length ? last[last.length - 1] : null;
    state.cadence = last.length ? 60 * last.length / last.reduce((x, y) => x + y, 0) : null;
    lastCycle(m.side, m.t_device_s);
    text($("walking"), state.cadence === null
      ? `${m.side === "L" ? "left" : "right"} foot strike at ${m.t_device_s.toFixed(2)} s`
      : `cadence ${state.cadence.toFixed(0)} steps/min, last step ${state.stepTime.toFixed(2)} s (${state.strikes.length} strikes)`);
  }

  function onStatus(m) {
    const d = m.daemon || {};
    const words = [];
    if (m.daemon_silent_s === null) words.push("no word from the acquisition daemon yet");
    else if (m.daemon_silent_s > 3) words.push(`the acquisition daemon has been silent for ${m.daemon_silent_s.toFixed(0)} s`);
    if (d.link === "waiting") words.push("waiting for the tracker (it does not answer yet)");
    else if (d.link && d.link !== "up") words.push(`the tracker link is ${d.link}`);
    if (d.skipped) words.push(`${d.skipped} frame(s) skipped by the tracker link`);
    if (state.reduced && state.reduced.length) words.push(`posed from fewer markers: ${state.reduced.join(", ")}`);
    if (d.refusing) words.push(`new trials are refused: ${d.refusing}`);
    const lost = d.dropped && d.dropped.subscribers ? Object.entries(d.dropped.subscribers) : [];
    for (const [who, counts] of lost) if (counts && counts.lost) words.push(`the ${who} lost ${counts.lost} message(s) on the bus`);
    const health = $("health");
    text(health, d.link ? `tracker ${d.link}, ${fmt(d.rate_hz)} Hz, ${d.frames} frames` : "waiting for the acquisition daemon");
    health.classList.toggle("bad", words.length > 0);
    const list = $("warnings");
    list.replaceChildren(...words.map((w) => { const li = document.createElement("li"); text(li, w); return li; }));
    state.trial = d.trial || null;
    showTrial();
    if (d.landmarks && (!subject() || subject() === d.landmarks.subject)) {   // the daemon's own count
      state.landmarksDone = new Set(d.landmarks.names);
      state.landmarksOf = d.landmarks.subject;
      showLandmarks();
    }
  }

  function showTrial() {
    const ts = $("trial-state");
    text(ts, state.trial ? `recording ${state.trial.subject} / ${state.trial.trial}` : "no trial recording");
    ts.classList.toggle("recording", !!state.trial);
  }

  function onEvent(m) {
    if (m.event === "landmark" && m.landmark) { state.landmarksDone.add(m.landmark); showLandmarks(); }
    if (m.event === "trial_start") { state.trial = { subject: m.subject, trial: m.trial }; showTrial(); }
    if (m.event === "trial_stop") { state.trial = null; showTrial(); }
    if (["trial_start", "trial_stop", "trial_saved", "trial_failed"].includes(m.event) && m.subject === subject()) askSession();
  }

  function onSaved(m) {               // a saved trial's flexion over 0-100 %, with the population's band
    state.savedTrial = m.trial;
    $("saved").hidden = false;
    text($("saved-name"), `${m.subject} / ${m.trial}`);
    text($("saved-bands"), m.bands ? `(population mean +- SD of ${m.trial_type})` : "(no population results given)");
    const box = $("saved-charts");
    box.replaceChildren();
    for (const joint of state.lab ? state.lab.joints : []) {
      const key = `${joint}_flexion`;
      if (m.curves[key]) bandChart(box, joint, m.trial, m.curves[key], m.bands && m.bands[key], "% of trial");
    }
  }

  // A saved walking trial against the reference population (--reference): each scored
  // variable's mean cycle of each side (left red, right green) over that side's reference mean
  // +- SD (thin, in the side's colour), and the trial's GPS.
  function sideName(v) { return /^[LR][A-Z]/.test(v) ? v.slice(1) : v; }
  function sideChart(box, name, l, r) {
    const div = document.createElement("div");
    div.className = "chart";
    div.dataset.variable = name;
    const h = document.createElement("h3");
    text(h, name.replace(/_/g, " "));
    div.append(h);
    box.append(div);
    const series = [{ label: "%" }];
    const data = [PERCENT];
    for (const [side, v, colour] of [["left", l, COLOURS[1]], ["right", r, COLOURS[2]]]) {
      if (!v) continue;
      if (v.curve) { series.push({ label: side, stroke: colour, width: 2 }); data.push(v.curve); }
      if (v.mean && v.sd) {
        for (const sign of [-1, 1]) {
          series.push({ label: `${side} ref ${sign < 0 ? "-" : "+"}SD`, stroke: colour, width: 0.5, dash: [3, 3] });
          data.push(v.mean.map((x, i) => x === null || v.sd[i] === null ? null : x + sign * v.sd[i]));
        }
      }
    }
    chart(div, { scales: { x: { time: false } }, axes: [{ label: "% of gait cycle" }, { label: "deg" }], series }, data);
  }
  function onCycles(m) {
    state.scoredTrial = m.trial;
    state.gps = m.gps;
    $("scored").hidden = false;
    text($("scored-name"), `${m.subject} / ${m.trial}`);
    const cycles = Object.entries(m.cycles || {}).map(([s, n]) => `${n} ${s === "L" ? "left" : "right"}`).join(", ");
    text($("scored-gps"), m.gps
      ? `GPS left ${m.gps.L.toFixed(1)} deg, right ${m.gps.R.toFixed(1)} deg, overall ${m.gps.overall.toFixed(1)} deg (cycles: ${cycles})`
      : `not scored: ${m.error}`);
    const box = $("scored-charts");
    box.replaceChildren();
    const left = Object.keys(m.sides.L || {}), right = Object.keys(m.sides.R || {});
    left.forEach((v, i) => sideChart(box, sideName(v), m.sides.L[v], m.sides.R && m.sides.R[right[i]]));
  }

  function onReply(m) {
    if (m.type === "reply" && m.request && m.request.cmd === "session") {   // asked in the background
      if (m.reply && m.reply.ok) showProtocol(m.reply);
      return;
    }
    const el = $("reply");
    const ok = m.type === "reply" && m.reply && m.reply.ok;
    el.classList.toggle("refused", !ok);
    if (m.type === "error") { state.errors += 1; text(el, `refused: ${m.error}`); }
    else if (!ok) { state.errors += 1; text(el, `refused by the daemon: ${m.reply.error}`); }
    else text(el, `${m.request.cmd}: done`);
  }

  ws.addEventListener("open", () => { state.connected = true; });
  ws.addEventListener("close", () => { state.connected = false; text($("health"), "disconnected from the dashboard"); $("health").classList.add("bad"); });
  ws.addEventListener("message", (ev) => {
    let m;
    try { m = JSON.parse(ev.data); } catch (e) { return; }
    if (m.type === "lab") { state.lab = m; makeCharts(m.joints); makeLandmarks(m.landmarks); }
    else if (m.type === "angles") onAngles(m);
    else if (m.type === "status") onStatus(m);
    else if (m.type === "event") onEvent(m);
    else if (m.type === "reply" || m.type === "error") onReply(m);
    else if (m.type === "trial_curves") onSaved(m);
    else if (m.type === "trial_cycles") onCycles(m);
    else if (m.type === "strike") onStrike(m);
    else if (m.type === "cycle_bands") state.bands = m;
  });
  $("start").addEventListener("click", () => send({ cmd: "start_trial", subject: $("subject").value.trim(), trial: $("trial").value.trim() }));
  $("stop").addEventListener("click", () => send({ cmd: "stop_trial" }));
  $("next").addEventListener("click", () => send({ cmd: "next_trial", subject: subject() }));
  $("subject").addEventListener("input", askSession);

  function frame() {                              // one redraw per display frame, at most
    if (dirty) {
      dirty = false;
      // one time axis: every chart shows the same last WINDOW_S seconds of the device clock
      let newest = -Infinity;
      for (const c of charts.values()) if (c.t.length) newest = Math.max(newest, c.t[c.t.length - 1]);
      state.axis = Number.isFinite(newest) ? [newest - WINDOW_S, newest] : null;
      for (const c of charts.values()) {
        c.plot.setData([c.t, ...c.y], state.axis === null);
        if (state.axis !== null) c.plot.setScale("x", { min: state.axis[0], max: state.axis[1] });
        if (c.plot.cursor.left == null || c.plot.cursor.left < 0) c.plot.setLegend({ idx: c.t.length - 1 });  // latest values
      }
      state.draws += 1;
    }
    const quiet = (performance.now() - lastAngles) / 1000;
    state.stopped = state.connected ? quiet > STOPPED_S : true;
    $("stopped").hidden = !state.stopped;
    text($("stopped-s"), quiet.toFixed(0));
    requestAnimationFrame(frame);
  }
  requestAnimationFrame(frame);
})();
