// The participant's side of the blind test. Every check that matters is repeated on the server.
"use strict";

const $ = (id) => document.getElementById(id);
let manifest = null;
let progress = null;
let waitTimer = null;

function show(section) {
  for (const id of ["intro", "test", "done"]) $(id).hidden = id !== section;
}

function showError(message) {
  $("error").textContent = message;
  $("error").hidden = !message;
}

async function api(method, path, body) {
  const options = { method, credentials: "same-origin", headers: {} };
  if (body !== undefined) {
    options.headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(body);
  }
  const response = await fetch(path, options);
  const data = await response.json();
  if (!response.ok) throw new Error(data.error || `request failed (${response.status})`);
  return data;
}

function nextClip() {
  const answered = new Set(progress.answered);
  return progress.clips.find((clip) => !answered.has(clip)) || null;
}

function updateSubmit() {
  const chosen = document.querySelector('input[name="answer"]:checked');
  $("submit").disabled = waitTimer !== null || !chosen;
}

function showClip() {
  const clip = nextClip();
  if (clip === null || progress.finished) {
    $("done-participant").textContent = `Participant: ${progress.participant_id}.`;
    show("done");
    return;
  }
  show("test");
  const number = progress.answered.length + 1;
  $("progress").textContent = `Clip ${number} of ${progress.clips.length}`;
  $("answer-form").reset();
  $("wait-note").hidden = false;
  if (waitTimer !== null) clearTimeout(waitTimer);
  // Answers open once the clip has played through once, counted from when it has loaded.
  waitTimer = -1;
  $("clip").dataset.clipId = clip;
  // A fresh query restarts the GIF from its first frame.
  $("clip").src = `/clips/${clip}.gif?t=${Date.now()}`;
  updateSubmit();
}

function clipLoaded() {
  if (waitTimer === null) return;
  if (waitTimer !== -1) clearTimeout(waitTimer);
  waitTimer = setTimeout(() => {
    waitTimer = null;
    $("wait-note").hidden = true;
    updateSubmit();
  }, manifest.seconds * 1000);
}

async function start(event) {
  event.preventDefault();
  showError("");
  try {
    progress = await api("POST", "/api/start", { participant_id: $("participant-id").value.trim() });
    showClip();
  } catch (error) {
    showError(error.message);
  }
}

async function answer(event) {
  event.preventDefault();
  const chosen = document.querySelector('input[name="answer"]:checked');
  if (!chosen) return;
  $("submit").disabled = true;
  showError("");
  try {
    progress = await api("POST", "/api/answer", {
      clip_id: $("clip").dataset.clipId,
      answer: chosen.value,
      comment: $("comment").value,
    });
    showClip();
  } catch (error) {
    showError(error.message);
    updateSubmit();
  }
}

async function init() {
  try {
    manifest = await api("GET", "/api/manifest");
    $("rules").textContent = manifest.rules;
    $("env-name").textContent = manifest.env_name;
    $("how-it-works").textContent = manifest.how_it_works;
    if (manifest.play_command) {
      $("play-command").textContent = manifest.play_command;
      $("play").hidden = false;
    }
    if (manifest.sample) {
      $("sample-clip").src = "/sample.gif";
      $("sample-box").hidden = false;
    }
    const state = await api("GET", "/api/state");
    if (state.participant_id !== null) {
      progress = state;
      showClip();
      return;
    }
    show("intro");
  } catch (error) {
    showError(error.message);
  }
}

$("start-form").addEventListener("submit", start);
$("clip").addEventListener("load", clipLoaded);
$("clip").addEventListener("error", () => showError("The clip could not be loaded: reload the page."));
$("answer-form").addEventListener("submit", answer);
for (const radio of document.querySelectorAll('input[name="answer"]')) {
  radio.addEventListener("change", updateSubmit);
}
init();
