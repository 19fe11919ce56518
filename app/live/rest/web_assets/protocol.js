// The participant's side of a study protocol on the feedback page (app/live/protocol/run.py): the
// step ("trial 3 of 6 - use your non-dominant hand - trace clockwise"), the start button, the
// comfort rating after each trial, the rest countdown, the end questionnaire (a ranking of the
// labels and NASA-TLX raw per label) and "done". It polls the participant's view, which names
// the modes only by their labels A, B, C; every question must be answered or explicitly
// skipped before it is sent. Without a protocol on the session the panel stays hidden.
"use strict";

(() => {
  const POLL_MS = 250;
  const query = new URLSearchParams(location.search);
  const session = query.get("session");
  const token = query.get("token");
  const base = `/api/sessions/${encodeURIComponent(session)}/protocol`;
  const panel = document.getElementById("protocol");
  const stepLine = document.getElementById("step");
  const question = document.getElementById("question");
  const loopTotal = document.getElementById("loop-total");
  let shown = "";      // the step the question area was built for
  let tlxScales = null;

  function url(path) {
    return token ? `${path}?token=${encodeURIComponent(token)}` : path;
  }

  async function call(path, body) {
    const response = await fetch(url(path), {
      method: body === undefined ? "GET" : "POST",
      headers: body === undefined ? {} : { "Content-Type": "application/json" },
      body: body === undefined ? undefined : JSON.stringify(body),
    });
    const data = await response.json().catch(() => ({}));
    return { ok: response.ok, status: response.status, data };
  }

  function el(tag, attributes = {}, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attributes)) {
      if (key === "onclick") node.addEventListener("click", value);
      else node.setAttribute(key, value);
    }
    node.append(...children);
    return node;
  }

  function problem(message) {
    const old = question.querySelector(".missing");
    if (old) old.remove();
    question.append(el("div", { class: "missing", role: "alert" }, message));
  }

  async function send(path, body) {
    const reply = await call(`${base}/${path}`, body);
    if (!reply.ok) problem(reply.data.detail || `refused (${reply.status})`);
    poll();
  }

  function startButton(view) {
    return el("button", {
      class: "primary", id: "start",
      onclick: () => send("start", { position: view.position }),
    }, `Start trial ${view.position}`);
  }

  function comfortQuestion(view) {
    const buttons = [];
    for (let value = 1; value <= 7; value += 1) {
      buttons.push(el("button", {
        "data-comfort": String(value),
        onclick: () => send("rating", { position: view.position, comfort: value }),
      }, String(value)));
    }
    return el("div", {},
      el("div", {}, `How comfortable was trial ${view.position} (mode ${view.label})?`),
      el("div", { class: "small" }, "1 = very uncomfortable, 7 = very comfortable"),
      el("div", {}, ...buttons),
      el("button", {
        id: "skip-comfort",
        onclick: () => send("rating", { position: view.position, comfort: null }),
      }, "Skip this question"));
  }

  function rankRow(label) {
    const select = el("select", { "data-rank": label },
      el("option", { value: "" }, "choose"),
      ...[1, 2, 3].map((r) => el("option", { value: String(r) }, String(r))),
      el("option", { value: "skip" }, "skip"));
    return el("tr", {}, el("td", {}, `mode ${label}`), el("td", {}, select));
  }

  function tlxRow(label, scale) {
    const slider = el("input", {
      type: "range", min: "0", max: "100", step: "5", "data-tlx": `${label}.${scale.key}`,
      "aria-label": `${scale.title}, mode ${label}`,
    });
    const value = el("span", { class: "small" }, "-");
    slider.addEventListener("input", () => {
      slider.dataset.touched = "1";
      value.textContent = slider.value;
    });
    const skip = el("input", { type: "checkbox", "data-skip": `${label}.${scale.key}` });
    return el("tr", {},
      el("td", {}, `${scale.title} (${label})`),
      el("td", { class: "small" }, scale.low), el("td", {}, slider),
      el("td", { class: "small" }, scale.high), el("td", {}, value),
      el("td", {}, el("label", {}, skip, " skip")));
  }

  function finalQuestions(view) {
    const ranking = el("table", {}, ...view.labels.map(rankRow));
    const tlx = el("table", {});
    for (const label of view.labels) for (const scale of tlxScales) tlx.append(tlxRow(label, scale));
    const submit = el("button", { class: "primary", id: "submit-final", onclick: () => {
      const missing = [];
      const ranks = {};
      for (const select of question.querySelectorAll("[data-rank]")) {
        if (select.value === "") missing.push(`rank of ${select.dataset.rank}`);
        ranks[select.dataset.rank] = select.value === "skip" ? null : Number(select.value);
      }
      const answers = {};
      for (const slider of question.querySelectorAll("[data-tlx]")) {
        const [label, key] = slider.dataset.tlx.split(".");
        const skipped = question.querySelector(`[data-skip="${slider.dataset.tlx}"]`).checked;
        if (!skipped && !slider.dataset.touched) missing.push(`${key} of ${label}`);
        answers[label] = answers[label] || {};
        answers[label][key] = skipped ? null : Number(slider.value);
      }
      if (missing.length) problem(`answer or skip: ${missing.join(", ")}`);
      else send("final", { ranking: ranks, tlx: answers });
    } }, "Send my answers");
    return el("div", {},
      el("p", {}, "Rank the modes by comfort: 1 = the most comfortable."), ranking,
      el("p", {}, "For each mode, how was the task? (NASA-TLX)"), tlx, submit);
  }

  function render(view) {
    panel.hidden = false;
    loopTotal.textContent = String(view.loops);
    const resting = view.step === "rest" ? ` - rest ${Math.ceil(view.rest_left)} s` : "";
    stepLine.textContent = view.text + (view.paused ? " - paused" : resting);
    const key = `${view.step}:${view.position}:${view.paused}`;
    if (key === shown) return;
    shown = key;
    panel.classList.toggle("full", view.step === "final");
    question.replaceChildren();
    if (view.paused && view.question === null) {
      question.append(el("div", {}, "Please wait: the experimenter has paused the study."));
    } else if (view.step === "ready") question.append(startButton(view));
    else if (view.step === "rating") question.append(comfortQuestion(view));
    else if (view.step === "final") question.append(finalQuestions(view));
  }

  async function poll() {
    const reply = await call(`${base}/participant`).catch(() => null);
    if (reply && reply.ok) render(reply.data);
    else if (reply && reply.status === 404) panel.hidden = true;
  }

  async function begin() {
    if (!session) return;
    const scales = await call("/api/protocol/tlx").catch(() => null);
    tlxScales = scales && scales.ok ? scales.data : [];
    poll();
    setInterval(poll, POLL_MS);
  }

  begin();
})();
