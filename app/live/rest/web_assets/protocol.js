// The participant's side of a study protocol on the feedback page (app/live/protocol/run.py): the
// step ("trial 3 of 6 - use your non-dominant hand - trace clockwise"), the start button, the
// comfort rating after each trial, the rest countdown, the end questionnaire (a ranking of the
// labels and NASA-TLX raw per label) and "done". It polls the participant's view, which names
// the modes only by their labels A, B, C; every question must be answered or explicitly
// skipped before it is sent. Without a protocol on the session the panel stays hidden.
//
// It marks the page for the CSS and for feedback.js: body data-protocol "on" or "none" (once
// known), class "participant" while a protocol runs (no ids, no counters in the corner: the
// corner says "trial N of 6 - mode X" from this view), data-step the protocol's step, and class
// "page" for the end questionnaire and the end, a page of its own without the canvas.
"use strict";

(() => {
  const POLL_MS = 250;
  const PAGE_STEPS = ["final", "done", "aborted"];
  const TRIAL_STEPS = ["ready", "running", "rating"];
  const query = new URLSearchParams(location.search);
  const session = query.get("session");
  const token = query.get("token");
  const base = `/api/sessions/${encodeURIComponent(session)}/protocol`;
  const body = document.body;
  const panel = document.getElementById("protocol");
  const stepLine = document.getElementById("step");
  const restLine = document.getElementById("rest");
  const question = document.getElementById("question");
  const hudStep = document.getElementById("hud-step");
  const loopTotal = document.getElementById("loop-total");
  let shown = "";      // the step the question area was built for
  let tlxScales = null;

  function url(path) {
    return token ? `${path}?token=${encodeURIComponent(token)}` : path;
  }

  async function call(path, payload) {
    const response = await fetch(url(path), {
      method: payload === undefined ? "GET" : "POST",
      headers: payload === undefined ? {} : { "Content-Type": "application/json" },
      body: payload === undefined ? undefined : JSON.stringify(payload),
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

  // A refusal or what is missing: in the questionnaire's slot above its button, else at the end.
  function problem(message) {
    const slot = question.querySelector("[data-problem]");
    if (slot) {
      slot.textContent = message;
      slot.hidden = false;
      return;
    }
    const old = question.querySelector(".missing");
    if (old) old.remove();
    question.append(el("div", { class: "missing", role: "alert" }, message));
  }

  async function send(path, payload) {
    const reply = await call(`${base}/${path}`, payload);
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
    const name = `Rank of mode ${label}`;
    const select = el("select", { "data-rank": label, id: `rank-${label}` },
      el("option", { value: "" }, "choose"),
      ...[1, 2, 3].map((r) => el("option", { value: String(r) }, String(r))),
      el("option", { value: "skip" }, "skip"));
    const row = el("div", { class: "rank-row", "data-name": name },
      el("label", { for: `rank-${label}` }, name), select);
    select.addEventListener("change", () => row.classList.remove("missing-item"));
    return row;
  }

  // One NASA-TLX item: unanswered until the participant clicks, drags or keys on its scale
  // (a click at the middle too): no thumb is drawn before, so no position looks like an answer.
  function tlxItem(label, scale) {
    const key = `${label}.${scale.key}`;
    const name = `${scale.title} (${label})`;
    const slider = el("input", {
      type: "range", min: "0", max: "100", step: "5", value: "50", "data-tlx": key,
      "aria-label": name, "aria-valuetext": "not answered",
    });
    const value = el("span", { class: "tlx-value" }, "not answered");
    const skip = el("input", { type: "checkbox", "data-skip": key });
    const item = el("div", { class: "tlx-item", "data-item": key, "data-name": name },
      el("div", { class: "tlx-head" },
        el("span", { class: "tlx-title" }, name), value,
        el("label", {}, skip, " skip")),
      el("div", { class: "tlx-scale" },
        el("span", { class: "small" }, scale.low), slider,
        el("span", { class: "small" }, scale.high)));
    function answered() {
      item.dataset.answered = "1";
      slider.dataset.touched = "1";
      value.textContent = slider.value;
      slider.setAttribute("aria-valuetext", slider.value);
      item.classList.remove("missing-item");
    }
    for (const event of ["pointerdown", "input", "change"]) slider.addEventListener(event, answered);
    slider.addEventListener("keydown", (event) => {
      if (/^(Arrow|Page|Home|End)/.test(event.key)) answered();
    });
    skip.addEventListener("change", () => {
      slider.disabled = skip.checked;
      item.classList.remove("missing-item");
      if (skip.checked) value.textContent = "skipped";
      else value.textContent = item.dataset.answered ? slider.value : "not answered";
    });
    return item;
  }

  function finalQuestions(view) {
    const ranking = el("section", { class: "block", id: "ranking" },
      el("h3", {}, "Ranking"),
      el("p", {}, "Rank the modes by comfort: 1 = the most comfortable."),
      ...view.labels.map(rankRow));
    const modes = view.labels.map((label) => el("section", { class: "block", "data-mode": label },
      el("h3", {}, `Mode ${label}`),
      el("p", { class: "small" },
        `How was the task with mode ${label}? Click or drag on each scale (NASA-TLX, 0 to 100), `
        + "or tick skip."),
      ...tlxScales.map((scale) => tlxItem(label, scale))));
    const slot = el("div", { class: "missing", role: "alert", "data-problem": "" });
    slot.hidden = true;
    // The answers as sent, and the rows neither answered nor skipped.
    function collect() {
      const missing = [];
      const ranks = {};
      for (const select of question.querySelectorAll("[data-rank]")) {
        if (select.value === "") missing.push(select.closest(".rank-row"));
        ranks[select.dataset.rank] = select.value === "skip" ? null : Number(select.value);
      }
      const answers = {};
      for (const slider of question.querySelectorAll("[data-tlx]")) {
        const [label, key] = slider.dataset.tlx.split(".");
        const skipped = question.querySelector(`[data-skip="${slider.dataset.tlx}"]`).checked;
        if (!skipped && !slider.dataset.touched) missing.push(slider.closest(".tlx-item"));
        answers[label] = answers[label] || {};
        answers[label][key] = skipped ? null : Number(slider.value);
      }
      return { missing, ranks, answers };
    }
    // Outline the missing rows and name them, as their rows are named, above the button.
    function showMissing(missing) {
      for (const row of question.querySelectorAll(".missing-item")) {
        row.classList.remove("missing-item");
      }
      for (const row of missing) row.classList.add("missing-item");
      if (!missing.length) {
        slot.hidden = true;
        return;
      }
      const what = missing.length === 1 ? "this item" : `these ${missing.length} items`;
      problem(`Answer or skip ${what}: ${missing.map((row) => row.dataset.name).join(", ")}`);
    }
    const submit = el("button", { class: "primary", id: "submit-final", onclick: () => {
      const { missing, ranks, answers } = collect();
      showMissing(missing);
      if (!missing.length) send("final", { ranking: ranks, tlx: answers });
    } }, "Send my answers");
    const form = el("div", {}, ranking, ...modes, slot, submit);
    // Once shown, the list follows the answers (an answered row leaves it).
    for (const event of ["input", "change", "pointerdown", "keydown"]) {
      form.addEventListener(event, () => {
        if (!slot.hidden) showMissing(collect().missing);
      });
    }
    return form;
  }

  function setProtocol(on) {
    body.dataset.protocol = on ? "on" : "none";
    body.classList.toggle("participant", on);
    if (on) return;
    panel.hidden = true;
    hudStep.hidden = true;
    body.classList.remove("page");
    delete body.dataset.step;
  }

  function render(view) {
    setProtocol(true);
    panel.hidden = false;
    body.dataset.step = view.step;
    body.classList.toggle("page", PAGE_STEPS.includes(view.step));
    loopTotal.textContent = String(view.loops);
    hudStep.hidden = !TRIAL_STEPS.includes(view.step);
    hudStep.textContent = `trial ${view.position} of ${view.of} \u00b7 mode ${view.label}`;
    stepLine.textContent = view.text;
    restLine.hidden = !(view.step === "rest" || view.paused);
    restLine.textContent = view.paused
      ? "paused by the experimenter"
      : `rest: ${Math.ceil(view.rest_left)} s`;
    const key = `${view.step}:${view.position}:${view.paused}`;
    if (key === shown) return;
    shown = key;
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
    else if (reply && reply.status === 404) setProtocol(false);
  }

  async function begin() {
    if (!session) {
      setProtocol(false);
      return;
    }
    const scales = await call("/api/protocol/tlx").catch(() => null);
    tlxScales = scales && scales.ok ? scales.data : [];
    poll();
    setInterval(poll, POLL_MS);
  }

  begin();
})();
