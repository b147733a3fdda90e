// The demo page: loads the weights, runs one inference per click on WebGPU and draws the
// traversability map and the candidates' waypoints over the frame.
import init, { Planner } from "./pkg/embodied_diffusion_web.js";

const $ = (id) => document.getElementById(id);
const status = (text, error = false) => {
  $("status").textContent = text;
  $("status").className = error ? "error" : "";
  document.body.dataset.state = error ? "error" : text.startsWith("ran") ? "done" : "busy";
};
const colours = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45"];

let planner = null;
let image = null;

async function loadWeights(file) {
  const bytes = file
    ? new Uint8Array(await file.arrayBuffer())
    : new Uint8Array(await (await fetch("assets/default.safetensors")).arrayBuffer());
  status(`creating the engine (${(bytes.length / 1e6).toFixed(1)} MB of weights)...`);
  planner = await Planner.create(bytes);
  const select = $("embodiment");
  select.innerHTML = "";
  for (const name of planner.embodiments) select.add(new Option(name, name));
  // The pose below is a ground robot's camera; start on "ugv" where the weights have it.
  if (planner.embodiments.includes("ugv")) select.value = "ugv";
  status(`engine on ${planner.selection}`);
  $("run").disabled = !image;
}

async function loadImage(src) {
  image = new Image();
  image.src = src;
  await image.decode();
  const c = $("frame");
  c.width = image.naturalWidth;
  c.height = image.naturalHeight;
  c.getContext("2d").drawImage(image, 0, 0);
  $("run").disabled = !planner;
}

function drawMap(plan) {
  const n = plan.mapSize;
  const t = plan.traversability;
  const small = new ImageData(n, n);
  for (let i = 0; i < n * n; i++) {
    const v = Math.max(0, Math.min(1, t[i])) * 255;
    small.data.set([255 - v, v, 40, 255], 4 * i);
  }
  const tmp = new OffscreenCanvas(n, n);
  tmp.getContext("2d").putImageData(small, 0, 0);
  const ctx = $("map").getContext("2d");
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(tmp, 0, 0, 256, 256);
}

function drawPaths(plan) {
  const c = $("frame");
  const ctx = c.getContext("2d");
  ctx.drawImage(image, 0, 0);
  const sx = c.width / plan.mapSize;
  const sy = c.height / plan.mapSize;
  ctx.lineWidth = Math.max(2, c.width / 160);
  for (let k = 0; k < plan.candidates; k++) {
    const w = plan.waypoints(k);
    if (w.length < 4) continue;
    ctx.strokeStyle = colours[k % colours.length];
    ctx.beginPath();
    for (let i = 0; i < w.length; i += 2) {
      const x = (w[i] + 0.5) * sx;
      const y = (w[i + 1] + 0.5) * sy;
      i === 0 ? ctx.moveTo(x, y) : ctx.lineTo(x, y);
    }
    ctx.stroke();
  }
  const [gx, gy] = plan.goal;
  ctx.fillStyle = "white";
  ctx.beginPath();
  ctx.arc((gx + 0.5) * sx, (gy + 0.5) * sy, ctx.lineWidth * 2, 0, 2 * Math.PI);
  ctx.fill();
}

async function run() {
  $("run").disabled = true;
  try {
    const c = $("frame");
    c.getContext("2d").drawImage(image, 0, 0);
    const pixels = c.getContext("2d").getImageData(0, 0, c.width, c.height);
    status("running...");
    const plan = await planner.plan(
      new Uint8Array(pixels.data.buffer), c.width, c.height, $("embodiment").value,
      new Float32Array([0, 0, 0.3, 0, 0.1, 0]), Number($("candidates").value), Number($("steps").value));
    drawMap(plan);
    drawPaths(plan);
    const drawn = [...Array(plan.candidates).keys()].filter((k) => plan.waypoints(k).length > 0).length;
    status(`ran on ${planner.backend}: ${plan.inferenceMs.toFixed(0)} ms (plan build ${plan.planBuildMs.toFixed(0)} ms); ` +
      `${drawn} of ${plan.candidates} candidates draw a path; goal cell ${plan.goal.map((v) => v.toFixed(0)).join(", ")}`);
  } catch (e) {
    status(`failed: ${e.message ?? e}`, true);
  } finally {
    $("run").disabled = false;
  }
}

$("weights").addEventListener("change", (e) => loadWeights(e.target.files[0]).catch((x) => status(`failed: ${x.message ?? x}`, true)));
$("image").addEventListener("change", (e) => loadImage(URL.createObjectURL(e.target.files[0])));
$("example").addEventListener("change", (e) => loadImage(e.target.value));
$("run").addEventListener("click", run);

// ?candidates=K&steps=N preset the form; ?autorun runs once when loaded (the tests use both).
const query = new URLSearchParams(location.search);
for (const key of ["candidates", "steps"]) if (query.has(key)) $(key).value = query.get(key);

try {
  await init();
  if (!navigator.gpu) throw new Error("this browser has no WebGPU (navigator.gpu); see README, In the browser");
  await loadImage($("example").value);
  await loadWeights(null);
  if (query.has("autorun")) await run();
} catch (e) {
  status(`failed: ${e.message ?? e}`, true);
}
