// adamesh serve's browser client (see index.html). window.adamesh exposes the state for tests:
// { status, frames, header, jawOpen, maxJawOpen, error, done, freeze }; window.adameshStart() starts streaming,
// window.adameshStop() sends "end"; state.freeze = true holds the face as it is (a test's screenshot);
// window.adameshMouthBox() is the mouth cavity's box on the canvas, in pixels.
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";

const params = new URLSearchParams(location.search);
const state = (window.adamesh = { status: "loading", frames: 0, header: null, jawOpen: 0, lipGap: 0, maxJawOpen: 0, error: null, done: null });
const statusEl = document.getElementById("status");
const setStatus = (s) => { state.status = s; statusEl.textContent = s; };

const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
renderer.setSize(innerWidth, innerHeight);
renderer.toneMapping = THREE.ACESFilmicToneMapping;
document.body.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x202428);
// The viewer's studio lights (as tools/gltf-check/page.html).
const key = new THREE.DirectionalLight(0xfff4e0, 2.6);
key.position.set(-0.6, 0.5, 0.62);
const fill = new THREE.DirectionalLight(0xb0c0ff, 0.6);
fill.position.set(0.75, 0.05, 0.55);
const rim = new THREE.DirectionalLight(0xffffff, 1.0);
rim.position.set(0.35, 0.45, -0.85);
scene.add(key, fill, rim, new THREE.HemisphereLight(0x2e3038, 0x0d0a09, 1.5));
const camera = new THREE.PerspectiveCamera(24, innerWidth / innerHeight, 0.01, 10);
addEventListener("resize", () => {
  renderer.setSize(innerWidth, innerHeight);
  camera.aspect = innerWidth / innerHeight;
  camera.updateProjectionMatrix();
});

// Meshes with morph targets, and for each the index of every streamed blendshape (by name).
let morphMeshes = [];
let headNode = null;
const mouthMeshes = [];
const deg = Math.PI / 180;

function applyFrame(f) {
  const names = state.header && state.header.blendshape_names;
  if (!names || state.freeze) return;
  for (const { mesh, index } of morphMeshes) {
    for (let i = 0; i < names.length; i++) {
      const t = index[i];
      if (t !== undefined) mesh.morphTargetInfluences[t] = f.blendshapes[i];
    }
  }
  if (headNode) headNode.rotation.set(f.head.pitch * deg, f.head.yaw * deg, f.head.roll * deg, "XYZ");
  const jaw = names.indexOf("jawOpen");
  state.jawOpen = jaw >= 0 ? f.blendshapes[jaw] : 0;
  // How far the lips part (what shows the mouth's dark inside): jawOpen less mouthClose.
  const close = names.indexOf("mouthClose");
  state.lipGap = state.jawOpen - (close >= 0 ? f.blendshapes[close] : 0);
  state.maxJawOpen = Math.max(state.maxJawOpen, state.jawOpen);
  state.frames += 1;
  state.lastFrame = f.frame;
  state.lastLatencyMs = f.latency_ms;
}

function indexMeshes() {
  const names = state.header.blendshape_names;
  morphMeshes = morphMeshes.map(({ mesh }) => ({
    mesh,
    index: names.map((n) => mesh.morphTargetDictionary[n]),
  }));
}

async function loadHead() {
  const gltf = await new GLTFLoader().loadAsync("/head.glb");
  scene.add(gltf.scene);
  gltf.scene.traverse((o) => {
    if (o.isMesh && o.morphTargetDictionary) morphMeshes.push({ mesh: o, index: [] });
    if (o.name === "head") headNode = o;
    if (o.isMesh && o.material && o.material.name === "mouth_cavity") mouthMeshes.push(o);
  });
  if (!morphMeshes.length) throw new Error("head.glb has no morph targets");
  const box = new THREE.Box3().setFromObject(gltf.scene);
  const centre = box.getCenter(new THREE.Vector3());
  const height = box.max.y - box.min.y;
  const dist = (0.6 * height) / Math.tan(THREE.MathUtils.degToRad(camera.fov / 2));
  camera.position.set(centre.x, centre.y + 0.05 * height, centre.z + dist);
  camera.lookAt(centre.x, centre.y, centre.z);
}

function toS16(block) {
  const out = new Int16Array(block.length);
  for (let i = 0; i < block.length; i++) {
    const v = Math.max(-1, Math.min(1, block[i]));
    out[i] = v < 0 ? v * 32768 : v * 32767;
  }
  return out.buffer;
}

let ws = null;
let audio = null;

async function start() {
  if (ws) return;
  const media = await navigator.mediaDevices.getUserMedia({
    audio: { channelCount: 1, echoCancellation: false, noiseSuppression: false, autoGainControl: false },
  });
  audio = new AudioContext();
  await audio.audioWorklet.addModule("/capture-worklet.js");
  const source = audio.createMediaStreamSource(media);
  const node = new AudioWorkletNode(audio, "adamesh-capture", { numberOfInputs: 1, numberOfOutputs: 0 });
  source.connect(node);
  const url = new URL("/v1/stream", location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  if (params.get("token")) url.searchParams.set("token", params.get("token"));
  ws = new WebSocket(url);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => {
    const startMsg = { type: "start", sample_rate: audio.sampleRate, channels: 1, format: "s16le" };
    if (params.get("lookahead_ms")) startMsg.lookahead_ms = Number(params.get("lookahead_ms"));
    if (params.get("profile")) startMsg.profile = params.get("profile");
    ws.send(JSON.stringify(startMsg));
    node.port.onmessage = (e) => { if (ws && ws.readyState === WebSocket.OPEN) ws.send(toS16(e.data)); };
    setStatus(`streaming at ${audio.sampleRate} Hz`);
  };
  ws.onmessage = (e) => {
    if (typeof e.data !== "string") return;
    const m = JSON.parse(e.data);
    if (m.type === "header") { state.header = m; indexMeshes(); }
    else if (m.type === "frame") applyFrame(m);
    else if (m.type === "done") { state.done = m; setStatus(`done: ${m.frames_sent} frames`); }
    else if (m.type === "error") { state.error = m.message; setStatus(`error: ${m.message}`); }
  };
  ws.onclose = (e) => { if (!state.done && !state.error) setStatus(`closed (${e.code} ${e.reason})`); ws = null; };
}

window.adameshMouthBox = () => {
  scene.updateMatrixWorld(true);
  const xs = [], ys = [];
  const v = new THREE.Vector3();
  const w = renderer.domElement.width, h = renderer.domElement.height;
  for (const m of mouthMeshes) {
    const pos = m.geometry.attributes.position;
    for (let i = 0; i < pos.count; i++) {
      m.getVertexPosition(i, v).applyMatrix4(m.matrixWorld).project(camera);
      xs.push((v.x * 0.5 + 0.5) * w);
      ys.push((0.5 - v.y * 0.5) * h);
    }
  }
  if (!xs.length) return null;
  return [Math.min(...xs), Math.min(...ys), Math.max(...xs), Math.max(...ys)].map(Math.round);
};

window.adameshStart = start;
window.adameshStop = () => { if (ws) ws.send(JSON.stringify({ type: "end" })); if (audio) audio.close(); };
document.getElementById("go").onclick = () => start().catch((e) => { state.error = String(e); setStatus(String(e)); });

function loop() {
  renderer.render(scene, camera);
  requestAnimationFrame(loop);
}

loadHead()
  .then(() => {
    setStatus("ready");
    loop();
    if (params.get("autostart")) start().catch((e) => { state.error = String(e); setStatus(String(e)); });
  })
  .catch((e) => { state.error = String(e); setStatus(`cannot load the head: ${e}`); });
