// The mixray view page: draws the latest frame, sends edits through the HTTP/JSON API
// (docs/view.md) and follows the server's frames over the /api/events WebSocket.
"use strict";

const $ = (id) => document.getElementById(id);
const canvas = $("frame");
const ctx = canvas.getContext("2d");
const state = { scene: null, selected: null, view: "composite", dragging: false, inFlight: false, pendingDrag: null,
  shown: null, loading: false, wanted: null, sent: new Map(), latencies: [] };

async function api(method, path, body, raw) {
  const init = { method, headers: {} };
  if (raw !== undefined) { init.body = raw; }
  else if (body !== undefined) { init.body = JSON.stringify(body); init.headers["Content-Type"] = "application/json"; }
  const response = await fetch(path, init);
  const data = await response.json();
  if (!response.ok) { showError(data.error || response.statusText); throw new Error(data.error); }
  return data;
}

function showError(message) {
  const box = $("errors");
  box.hidden = false;
  box.textContent = message;
}

function clearError() { $("errors").hidden = true; }

// A refused request is shown in the error box by api(); its rejection needs no second report.
window.addEventListener("unhandledrejection", (event) => event.preventDefault());

// ---- frames -------------------------------------------------------------------------

function requestFrame(info) {
  state.wanted = info;
  if (!state.loading) loadFrame();
}

function loadFrame() {
  const info = state.wanted;
  state.wanted = null;
  state.loading = true;
  const img = new Image();
  img.onload = () => {
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(img, 0, 0, canvas.width, canvas.height);
    state.shown = info;
    state.loading = false;
    noteLatency(info.edit_id);
    $("status").textContent = `edit ${info.edit_id} · ${info.quality} · ${info.spp} spp · ${info.width}×${info.height}`;
    if (state.wanted) loadFrame();
  };
  img.onerror = () => { state.loading = false; if (state.wanted) loadFrame(); };
  img.src = `/api/frame.png?view=${state.view}&e=${info.edit_id}&q=${info.quality}&s=${info.spp}&f=${info.frame}`;
}

function noteLatency(editId) {
  const now = performance.now();
  for (const [id, t] of state.sent) {
    if (id <= editId) { state.latencies.push((now - t) / 1000); state.sent.delete(id); }
  }
}

setInterval(() => {
  if (state.latencies.length === 0) return;
  const batch = state.latencies.splice(0);
  api("POST", "/api/stats", { latencies_s: batch }).catch(() => {});
}, 2000);

function connect() {
  const ws = new WebSocket(`ws://${location.host}/api/events`);
  ws.onmessage = (event) => {
    const msg = JSON.parse(event.data);
    if (msg.type === "scene") { applyScene(msg); if (msg.frame) requestFrame(msg.frame); }
    else if (msg.type === "frame") {
      requestFrame(msg);
      if (msg.fps) $("fps").textContent = `${msg.fps.toFixed(1)} fps`;
      if (state.scene && state.scene.sequence) { $("seek").value = msg.frame; $("frameno").textContent = `frame ${msg.frame}`; }
    } else if (msg.type === "error") showError(msg.message);
  };
  ws.onclose = () => { $("status").textContent = "disconnected; retrying…"; setTimeout(connect, 1000); };
}

// ---- scene panel --------------------------------------------------------------------

function applyScene(scene) {
  state.scene = scene;
  const views = $("view");
  if (views.options.length === 0) {
    for (const v of scene.views) views.add(new Option(v, v));
  }
  if (!$("save-name").value) $("save-name").value = scene.default_save_name;
  const env = scene.environment;
  const box = $("env");
  if (!box.dataset.built) {
    box.dataset.built = "1";
    const keys = env.keys === "up" ? [["yaw", env.yaw]] : env.rotation.map((v, k) => [`rotation ${"XYZ"[k]}`, v]);
    keys.forEach(([label, value], k) => {
      const row = document.createElement("label");
      row.innerHTML = `${label} <input type="range" min="-180" max="180" step="1" value="${value}" data-k="${k}">`;
      row.querySelector("input").addEventListener("change", sendEnvironment);
      box.appendChild(row);
    });
    if (env.exposure) $("exposure").value = Math.log2(env.exposure).toFixed(2);
    showExposure();
  }
  if (scene.sequence) {
    $("sequence").hidden = false;
    $("seek").max = scene.sequence.frames - 1;
    $("play").textContent = scene.sequence.playing ? "pause" : "play";
  }
  if (scene.errors && scene.errors.length) showError(scene.errors[scene.errors.length - 1]);
  select(state.selected !== null && state.selected < scene.objects.length ? state.selected : null);
}

async function refreshScene() { applyScene(await api("GET", "/api/scene")); }

function select(index) {
  state.selected = index;
  $("object").classList.toggle("disabled", index === null);
  if (index === null) { $("selected").textContent = "(click one)"; return; }
  const obj = state.scene.objects[index];
  $("selected").textContent = `${index}: ${obj.name || obj.mesh}`;
  $("translate").value = JSON.stringify(obj.translate || [0, 0, 0]);
  $("rotate").value = JSON.stringify(obj.rotate || [0, 0, 0]);
  $("scale").value = JSON.stringify(obj.scale === undefined ? 1 : obj.scale);
  const m = obj.material || {};
  $("mtype").value = m.type || "diffuse";
  if (m.albedo) $("albedo").value = "#" + m.albedo.map((c) => Math.round(c * 255).toString(16).padStart(2, "0")).join("");
}

function showExposure() { $("exposure-value").textContent = (2 ** Number($("exposure").value)).toPrecision(3); }

async function sendEnvironment() {
  const values = [...$("env").querySelectorAll("input")].map((i) => Number(i.value));
  const body = state.scene.environment.keys === "up" ? { yaw: values[0] } : { rotation: values };
  await edit("PATCH", "/api/environment", body);
}

async function edit(method, path, body) {
  const t = performance.now();
  const result = await api(method, path, body);
  clearError();
  if (result.edit_id) state.sent.set(result.edit_id, t);
  return result;
}

async function patchSelected(body) {
  if (state.selected === null) return;
  await edit("PATCH", `/api/objects/${state.selected}`, body);
  await refreshScene();
}

// ---- pointer: pick and drag on the real surface ----------------------------------------

function fractions(event) {
  const r = canvas.getBoundingClientRect();
  return { x: Math.min(Math.max((event.clientX - r.left) / r.width, 0), 1),
           y: Math.min(Math.max((event.clientY - r.top) / r.height, 0), 1) };
}

canvas.addEventListener("pointerdown", async (event) => {
  const p = fractions(event);
  const hit = await api("GET", `/api/pick?x=${p.x}&y=${p.y}`);
  select(hit.object);
  state.dragging = hit.object !== null;
  if (state.dragging) canvas.setPointerCapture(event.pointerId);
});

canvas.addEventListener("pointermove", (event) => {
  if (!state.dragging) return;
  state.pendingDrag = { ...fractions(event), align: event.shiftKey };
  if (!state.inFlight) sendDrag();
});

async function sendDrag() {
  const p = state.pendingDrag;
  state.pendingDrag = null;
  state.inFlight = true;
  try {
    await edit("POST", `/api/objects/${state.selected}/place`, p);
  } finally {
    state.inFlight = false;
  }
  if (state.pendingDrag) sendDrag();
}

canvas.addEventListener("pointerup", async () => {
  if (!state.dragging) return;
  state.dragging = false;
  while (state.inFlight) await new Promise((r) => setTimeout(r, 10));
  await refreshScene();
});

canvas.addEventListener("keydown", (event) => {
  if (state.selected === null) return;
  const obj = state.scene.objects[state.selected];
  const rotate = [...(obj.rotate || [0, 0, 0])];
  const scale = obj.scale === undefined ? 1 : obj.scale;
  const times = (f) => (Array.isArray(scale) ? scale.map((s) => s * f) : scale * f);
  if (event.key === "[" || event.key === "]") { rotate[1] += event.key === "]" ? 15 : -15; patchSelected({ rotate }); }
  else if (event.key === "+" || event.key === "=") patchSelected({ scale: times(1.1) });
  else if (event.key === "-") patchSelected({ scale: times(1 / 1.1) });
  else if (event.key === "Delete") $("delete").click();
});

// ---- controls -------------------------------------------------------------------------

for (const key of ["translate", "rotate", "scale"]) {
  $(key).addEventListener("change", () => {
    try { patchSelected({ [key]: JSON.parse($(key).value) }); } catch (e) { showError(`${key}: ${e.message}`); }
  });
}

$("apply-material").addEventListener("click", () => {
  const hex = $("albedo").value;
  const albedo = [1, 3, 5].map((k) => parseInt(hex.slice(k, k + 2), 16) / 255);
  const material = { type: $("mtype").value, albedo };
  if (material.type === "phong") {
    material.exponent = Number($("exponent").value);
    const s = Number($("specular").value);
    material.specular = [s, s, s];
  }
  patchSelected({ material });
});

$("delete").addEventListener("click", async () => {
  if (state.selected === null) return;
  await edit("DELETE", `/api/objects/${state.selected}`);
  state.selected = null;
  await refreshScene();
});

$("add").addEventListener("click", async () => {
  let mesh = $("mesh").value;
  const file = $("upload").files[0];
  if (file) mesh = (await api("POST", `/api/upload?name=${encodeURIComponent(file.name)}`, undefined, file)).mesh;
  if (!mesh) { showError("give a mesh file or upload one"); return; }
  const result = await edit("POST", "/api/objects", { mesh, translate: [0, 0, 1], scale: 0.1 });
  await refreshScene();
  select(result.index);
});

$("exposure").addEventListener("input", showExposure);
$("exposure").addEventListener("change", () => edit("PATCH", "/api/environment", { exposure: 2 ** Number($("exposure").value) }));
$("view").addEventListener("change", () => { state.view = $("view").value; if (state.shown) requestFrame(state.shown); });

$("save").addEventListener("click", async () => {
  const result = await api("POST", "/api/save", { name: $("save-name").value, overwrite: $("overwrite").checked });
  $("files").textContent = `saved ${result.path}`;
  $("save-name").value = "";
  await refreshScene();
});

$("export").addEventListener("click", async () => {
  const result = await api("POST", "/api/export", {});
  const box = $("files");
  box.textContent = `exported to ${result.folder}: `;
  for (const f of result.files) {
    const a = document.createElement("a");
    a.href = f; a.textContent = f.split("/").pop() + " "; box.appendChild(a);
  }
});

$("play").addEventListener("click", async () => {
  const playing = $("play").textContent === "pause";
  await api("POST", "/api/playback", { action: playing ? "pause" : "play" });
  $("play").textContent = playing ? "play" : "pause";
});
$("step").addEventListener("click", () => api("POST", "/api/playback", { action: "step" }));
$("seek").addEventListener("change", () => api("POST", "/api/playback", { action: "seek", frame: Number($("seek").value) }));

connect();
