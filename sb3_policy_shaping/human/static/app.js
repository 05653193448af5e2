// The teaching page of sb3-policy-shaping's HumanFeedbackCallback: shows the frames the server streams and sends
// the person's key presses as labels. Plain JavaScript, no library.
"use strict";
(() => {
  const params = new URLSearchParams(location.search);
  const token = params.get("token") || "";
  const trainerParam = params.get("trainer");
  const $ = (id) => document.getElementById(id);

  let actionNames = [];
  let reactionTime = 0.2;
  let creditWindow = 2.0; // seconds: a press names the frames shown this long before it (the server credits them)
  // The feedback frames displayed: {step, action, at, until (performance.now(): shown, replaced), wall (s since epoch)}
  let shown = [];
  let state = { feedback: true, paused: false };
  let socket = null;
  let open = false;
  let ended = false;
  let refused = null; // why the server refuses this page's connection (then it stops trying)
  let observationNames = null;
  let arrivals = []; // when the last frames arrived (performance.now()): the frame rate measured
  let retry = 500;
  let chain = Promise.resolve(); // messages are handled one after the other (a frame is shown before the next)
  let messageTimer = null;

  function showMessage(text, isError) {
    const box = $("message");
    box.textContent = text;
    box.className = "message " + (isError ? "error" : "info");
    clearTimeout(messageTimer);
    messageTimer = setTimeout(() => { box.textContent = ""; box.className = "message"; }, isError ? 6000 : 2500);
  }

  function format(value, digits) {
    return value === null || value === undefined ? "–" : Number(value).toFixed(digits);
  }

  function updateStatus() {
    let text = "connected";
    if (ended) text = "training ended";
    else if (refused !== null) text = "refused";
    else if (!open) text = socket && socket.readyState === WebSocket.CONNECTING ? "connecting" : "disconnected";
    else if (state.paused) text = "paused"; // (training pauses at any time, also after the feedback period)
    else if (!state.feedback) text = "feedback finished";
    const status = $("status");
    status.textContent = text;
    status.className = "status " + text.replace(/ /g, "-");
    $("button-pause").firstChild.textContent = state.paused ? "resume " : "pause ";
    for (const button of document.querySelectorAll(".critique button, .advice button")) {
      button.disabled = !open || !state.feedback || ended;
    }
    for (const button of document.querySelectorAll(".controls button")) {
      button.disabled = !open || ended; // (pause and pace work after the feedback period, not once training ended)
    }
  }

  function applyState(message) {
    state = Object.assign(state, message);
    $("labels").textContent = String(message.labels);
    if (message.presses !== undefined) $("presses").textContent = String(message.presses);
    $("return").textContent = format(message.episode_return, 2);
    $("episodes").textContent = String(message.episodes);
    $("temperature").textContent = format(message.temperature, 3);
    $("schedule-name").textContent = message.schedule_name || "beta";
    $("schedule").textContent = format(message.schedule, 4);
    $("fps").textContent = format(message.fps, 1);
    $("fps-measured").textContent = measuredFps();
    $("feedback-stop").textContent = String(message.feedback_stop);
    // The agent's queries (not with every step open: "every_step" without a budget)
    const marks = message.marks_queries === true;
    const hasBudget = marks && message.budget !== null && message.budget !== undefined;
    $("queries-row").hidden = !marks;
    $("queries").textContent = String(message.queries === undefined ? 0 : message.queries);
    $("budget-row").hidden = !hasBudget;
    $("budget-left").textContent = hasBudget ? message.budget_left + " of " + message.budget : "–";
    if (!state.feedback) showAsks(null); // (feedback finished: nothing is asked)
    if (Array.isArray(message.returns)) drawReturns(message.returns);
    updateStatus();
  }

  function drawReturns(returns) {
    const canvas = $("returns-plot");
    const context = canvas.getContext("2d");
    const width = canvas.width, height = canvas.height;
    context.clearRect(0, 0, width, height);
    context.fillStyle = "#8b95a7";
    context.font = "12px sans-serif";
    context.fillText(returns.length ? "episode returns (last " + returns.length + ")" : "episode returns: none yet", 6, 14);
    const values = returns.filter((value) => value !== null);
    if (values.length < 1) return;
    const low = Math.min(0, ...values), high = Math.max(1e-9, ...values);
    const x = (index) => 6 + (index / Math.max(1, returns.length - 1)) * (width - 12);
    const y = (value) => height - 6 - ((value - low) / (high - low)) * (height - 28);
    context.strokeStyle = "#4fa3ff";
    context.lineWidth = 2;
    context.beginPath();
    returns.forEach((value, index) => {
      if (value === null) return;
      if (index === 0) context.moveTo(x(index), y(value)); else context.lineTo(x(index), y(value));
    });
    context.stroke();
    context.fillText("max " + high.toFixed(1), width - 70, 14);
  }

  // "The agent asks": the frame shown is of a step the agent asks about (null: not asked)
  function showAsks(message) {
    const asks = message !== null && message.asks === true && message.action !== null && message.action !== undefined;
    $("asks").hidden = !asks;
    $("frame-box").classList.toggle("asked", asks);
    if (!asks) { $("asks-detail").textContent = ""; return; }
    let detail = "“" + message.action_name + "” at step " + message.step + ": → right or ← wrong";
    if (message.budget !== null && message.budget !== undefined) {
      detail += " · query " + message.queries + " of " + message.budget;
    }
    $("asks-detail").textContent = detail;
  }

  function showImage(src) {
    const image = $("frame");
    return new Promise((resolve) => {
      image.onload = () => resolve();
      image.onerror = () => resolve();
      image.src = src;
    });
  }

  function showObservation(observation) {
    const panel = $("observation");
    if (observation === null || observation === undefined) {
      panel.textContent = "(no observation: feedback finished)";
      panel.dataset.values = "null";
      return;
    }
    panel.dataset.values = JSON.stringify(observation);
    const lines = [];
    const named = Array.isArray(observation) && Array.isArray(observationNames) && observationNames.length === observation.length;
    const add = (prefix, values) => values.forEach((value, index) => {
      const name = named ? " " + observationNames[index] : "";
      lines.push(prefix + String(index).padStart(2) + name + ": " + (value === null ? "nan" : value.toFixed(5)));
    });
    if (Array.isArray(observation)) add("", observation);
    else for (const key of Object.keys(observation)) add(key + " ", observation[key]);
    panel.textContent = lines.join("\n");
  }

  function buildAdvice() {
    const box = $("advice");
    box.textContent = "";
    actionNames.forEach((name, index) => {
      const button = document.createElement("button");
      button.type = "button";
      button.id = "button-advice-" + index;
      button.textContent = name + " ";
      if (index < 10) { // (a digit key for actions 0..9; the button for any action)
        const key = document.createElement("kbd");
        key.textContent = String(index);
        button.appendChild(key);
      }
      onClick(button, () => sendLabel("advice", index));
      box.appendChild(button);
    });
    $("last-digit").textContent = String(Math.min(9, actionNames.length - 1));
  }

  async function handle(message) {
    if (message.type === "hello") {
      actionNames = message.action_names || [];
      reactionTime = Number(message.reaction_time) || 0;
      creditWindow = Number(message.credit_window) || 2.0;
      observationNames = Array.isArray(message.observation_names) ? message.observation_names : null;
      $("task").textContent = message.task || "Teach the agent: say whether each action shown was right.";
      $("directional-note").hidden = message.directional !== true;
      const credit = message.credit || { credit: "point" };
      $("credit-note").textContent = credit.credit === "point"
        ? "A key labels the frame shown " + reactionTime + " s before you press it."
        : "A key labels the frames shown about " + Number(credit.median).toFixed(2) + " s before you press it (" +
          credit.credit + " credit, spread over the frames around then).";
      const othersWeight = Number(message.advice_others_weight);
      if (message.advice_others_weight !== undefined && Number.isFinite(othersWeight)) {
        $("advice-others").textContent = othersWeight > 0
          ? " (each other action: not right, at weight " + Number(othersWeight.toPrecision(3)) + ")"
          : " (the other actions are not labelled)";
      }
      $("trainer").textContent = "teaching as " + message.trainer + " (connection " + message.connection + ")";
      buildAdvice();
      updateStatus();
    } else if (message.type === "frame") {
      await showImage(message.image);
      const now = performance.now();
      arrivals.push(now);
      if (arrivals.length > 30) arrivals.shift();
      if (shown.length && shown[shown.length - 1].until === null) shown[shown.length - 1].until = now;
      if (message.action !== null && message.action !== undefined) {
        shown.push({ step: message.step, action: message.action, at: now, until: null, wall: Date.now() / 1000 });
        if (shown.length > 2000) shown = shown.slice(-1000);
        $("step").textContent = String(message.step);
        $("action").textContent = message.action_name;
        $("action").dataset.action = String(message.action);
      } else {
        $("step").textContent = String(message.step);
        $("action").textContent = "–";
        $("action").dataset.action = "";
      }
      showObservation(message.observation);
      showAsks(message);
      // The step ended an episode: the environment has reset, the frame shows the next episode's first state
      const episodeEnd = $("episode-end");
      episodeEnd.hidden = !message.done;
      episodeEnd.textContent = message.done ? "episode ended: new episode shown (a label is for the last step)" : "";
      applyState(message);
    } else if (message.type === "state") {
      applyState(message);
    } else if (message.type === "ack") {
      const what = message.kind === "advice" ? "advice" : (message.labels_given[0] ? "right" : "wrong");
      const again = message.replaced ? " (it replaces your earlier label of this step)" : "";
      const frames = Array.isArray(message.credited) && message.credited.length > 1
        ? " (credited to " + message.credited.length + " frames)" : "";
      showMessage("step " + message.step + ": " + what + " recorded" + frames + again, false);
    } else if (message.type === "error") {
      showMessage(message.message, true);
    } else if (message.type === "end") {
      ended = true;
      showAsks(null);
      showEnd(message);
      applyState(message);
    }
  }

  // The frame rate the page really shows (the last 30 frames)
  function measuredFps() {
    if (arrivals.length < 2) return "–";
    const seconds = (arrivals[arrivals.length - 1] - arrivals[0]) / 1000;
    return seconds > 0 ? ((arrivals.length - 1) / seconds).toFixed(1) : "–";
  }

  function showEnd(message) {
    const detail = $("end-detail");
    detail.textContent = "";
    const line = (text, path) => {
      const row = document.createElement("div");
      row.append(text);
      if (path) { const code = document.createElement("code"); code.textContent = path; row.append(" ", code); }
      detail.appendChild(row);
    };
    const pressed = message.presses === undefined ? "" : " (" + String(message.presses) + " key presses)";
    line(String(message.labels) + " labels given" + pressed + " over " + String(message.num_timesteps) + " steps.", null);
    if (message.model_path) line("The model is saved to", message.model_path); else line("The model was not saved to a file (no --save).", null);
    if (message.feedback_log) line("Every label is recorded in", message.feedback_log);
    $("end-screen").hidden = false;
  }

  // null: nothing refuses the page (the training may just be busy or gone); else why the server refuses it
  async function checkRefusal() {
    const url = new URL("/check", location.href);
    url.search = "";
    url.searchParams.set("token", token);
    if (trainerParam) url.searchParams.set("trainer", trainerParam);
    try {
      const response = await fetch(url.toString(), { cache: "no-store" });
      if (response.status === 403) return "the address's token is not this training's: open the address the training printed";
      if (!response.ok) return null;
      const answer = await response.json();
      return answer.ok ? null : String(answer.reason);
    } catch (error) {
      return null; // (the server is not reachable: training may have ended; keep trying)
    }
  }

  function refuse(reason) {
    refused = reason;
    const box = $("message");
    clearTimeout(messageTimer);
    box.className = "message error refused-reason";
    box.textContent = "This page cannot teach: " + reason + ". (It stopped trying; reload it once that is fixed.)";
    updateStatus();
  }

  function connect() {
    const url = new URL("/ws", location.href);
    url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
    url.search = "";
    url.searchParams.set("token", token);
    if (trainerParam) url.searchParams.set("trainer", trainerParam);
    socket = new WebSocket(url.toString());
    updateStatus();
    socket.onopen = () => { open = true; retry = 500; updateStatus(); };
    let opened = false;
    socket.addEventListener("open", () => { opened = true; });
    socket.onmessage = (event) => {
      let message;
      try { message = JSON.parse(event.data); } catch (error) { showMessage("bad message from the server", true); return; }
      chain = chain.then(() => handle(message)).catch((error) => showMessage(String(error), true));
    };
    socket.onclose = () => {
      open = false;
      updateStatus();
      if (ended) return;
      if (opened) { setTimeout(connect, retry); return; }
      // Refused before it opened: ask the server why (a browser cannot read the refusal itself)
      checkRefusal().then((reason) => {
        if (reason !== null) { refuse(reason); return; }
        setTimeout(connect, retry);
        retry = Math.min(5000, retry * 2);
      });
    };
  }

  function send(message) {
    if (!open) { showMessage("not connected to the training", true); return false; }
    socket.send(JSON.stringify(message));
    return true;
  }

  // The frames shown in the creditWindow seconds before a key press, newest first, by this page's clock:
  // [step, seconds before the press it appeared, seconds before the press it was replaced (0: on screen)]
  function framesBefore(pressedAt) {
    const frames = [];
    const seconds = (time) => Math.round(Math.max(0, pressedAt - time)) / 1000;
    for (let index = shown.length - 1; index >= 0 && frames.length < 160; index--) {
      const frame = shown[index];
      const until = frame.until === null ? pressedAt : frame.until;
      if (pressedAt - until > creditWindow * 1000) break;
      frames.push([frame.step, seconds(frame.at), seconds(until)]);
    }
    return frames;
  }

  function sendLabel(kind, value) {
    const pressed = performance.now();
    const pressedWall = Date.now() / 1000;
    if (!state.feedback) { showMessage("feedback finished: labels are no longer taken", true); return; }
    const frames = framesBefore(pressed);
    const onScreen = shown.length ? shown[shown.length - 1] : null;
    if (onScreen === null || frames.length === 0) { showMessage("no frame of the agent shown yet: nothing sent", true); return; }
    const message = { type: kind, step: onScreen.step, shown_at: onScreen.wall, pressed_at: pressedWall, frames: frames };
    if (kind === "label") { message.label = value; message.action = onScreen.action; } else { message.action = value; }
    send(message);
  }

  function togglePause() { send({ type: state.paused ? "resume" : "pause" }); }

  function toggleObservation() {
    const panel = $("observation");
    panel.hidden = !panel.hidden;
    $("toggle-observation").firstChild.textContent = panel.hidden ? "show observation " : "hide observation ";
  }

  function onClick(button, action) {
    button.addEventListener("click", () => { action(); button.blur(); });
  }

  onClick($("button-right"), () => sendLabel("label", 1));
  onClick($("button-wrong"), () => sendLabel("label", 0));
  onClick($("button-pause"), togglePause);
  onClick($("button-faster"), () => send({ type: "faster" }));
  onClick($("button-slower"), () => send({ type: "slower" }));
  onClick($("toggle-observation"), toggleObservation);

  document.addEventListener("keydown", (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    const key = event.key;
    let act = null;
    if (key === "ArrowRight" || key === "g") act = () => sendLabel("label", 1);
    else if (key === "ArrowLeft" || key === "b") act = () => sendLabel("label", 0);
    else if (/^[0-9]$/.test(key) && Number(key) < actionNames.length) act = () => sendLabel("advice", Number(key));
    else if (key === " " || key === "Spacebar") act = togglePause;
    else if (key === "+" || key === "=") act = () => send({ type: "faster" });
    else if (key === "-" || key === "_") act = () => send({ type: "slower" });
    else if (key === "o") act = toggleObservation;
    if (act === null) return;
    event.preventDefault();
    if (!event.repeat) act();
  });

  drawReturns([]);
  connect();
})();
