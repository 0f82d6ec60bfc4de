// tracc HTML player: plays the rollouts in the JSON block `tracc-data` with three.js.
//
// The world is MuJoCo's: z up, metres. Poses in the data are MuJoCo's: position xyz, then the
// quaternion **wxyz**; three.js quaternions are **xyzw** (`Quaternion.set(x, y, z, w)`), so
// every pose is reordered where it is applied (`applyPose`).
import * as THREE from "three";

const $ = (id) => document.getElementById(id);

const player = {
  ready: false,
  error: null,
  frame: 0,
  playing: false,
  frames: 0,
  take: 0,
  play: () => play(),
  pause: () => pause(),
  seek: (frame) => seek(frame),
  setTake: (index) => setTake(index),
};
window.traccPlayer = player;

/** Little-endian f32 values from base64. */
function decodeF32(b64) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  const view = new DataView(bytes.buffer);
  const out = new Float32Array(bytes.length >> 2);
  for (let i = 0; i < out.length; i++) out[i] = view.getFloat32(4 * i, true);
  return out;
}

function fail(message) {
  player.error = String(message);
  const m = $("message");
  m.textContent = "The player cannot start: " + player.error;
  m.style.display = "flex";
}

const data = JSON.parse($("tracc-data").textContent);
const takes = data.takes.map((t) => ({
  ...t,
  poses: decodeF32(t.poses_f32_b64),
  ghostPoses: decodeF32(t.ghost_poses_f32_b64),
  pelvis: decodeF32(t.pelvis_pos_in_world_m_f32_b64),
  termValues: decodeF32(t.terms_f32_b64),
}));

// ---------------------------------------------------------------- renderer, lights, floor

let renderer;
const canvas = $("view");
try {
  renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
} catch (e) {
  fail("WebGL is not available (" + (e && e.message ? e.message : e) + ")");
}

const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1b2229);
scene.fog = new THREE.Fog(0x1b2229, 12, 28); // the floor's far edge fades out
const camera = new THREE.PerspectiveCamera(45, 1, 0.02, 200);
camera.up.set(0, 0, 1);

const hemi = new THREE.HemisphereLight(0xdfe8f2, 0x2a2f35, 1.6);
hemi.position.set(0, 0, 1);
scene.add(hemi);
const sun = new THREE.DirectionalLight(0xffffff, 2.2);
sun.castShadow = true;
sun.shadow.mapSize.set(1024, 1024);
sun.shadow.camera.left = -3;
sun.shadow.camera.right = 3;
sun.shadow.camera.top = 3;
sun.shadow.camera.bottom = -3;
sun.shadow.camera.near = 0.1;
sun.shadow.camera.far = 20;
sun.shadow.bias = -0.0005;
scene.add(sun);
scene.add(sun.target);
const fill = new THREE.DirectionalLight(0x9fb8d8, 0.6);
scene.add(fill);
scene.add(fill.target);

const grid = new THREE.GridHelper(40, 80, 0x51606e, 0x34404b);
grid.rotation.x = Math.PI / 2; // GridHelper lies in three's xz plane; ours is z up.
grid.position.z = 0.001;
scene.add(grid);

function checkerTexture() {
  const c = document.createElement("canvas");
  c.width = c.height = 64;
  const g = c.getContext("2d");
  g.fillStyle = "#2b3a48";
  g.fillRect(0, 0, 64, 64);
  g.fillStyle = "#243240";
  g.fillRect(0, 0, 32, 32);
  g.fillRect(32, 32, 32, 32);
  const tex = new THREE.CanvasTexture(c);
  tex.colorSpace = THREE.SRGBColorSpace;
  tex.wrapS = tex.wrapT = THREE.RepeatWrapping;
  tex.magFilter = THREE.NearestFilter;
  return tex;
}

// ---------------------------------------------------------------- geoms

const FLOOR_M = 60;

function geometryFor(g) {
  const [a, b, c] = g.size;
  switch (g.kind) {
    case "sphere":
      return new THREE.SphereGeometry(a, 24, 16);
    case "capsule": // MuJoCo: radius, half-length along local z; three.js: along y.
      return new THREE.CapsuleGeometry(a, 2 * b, 8, 16).rotateX(Math.PI / 2);
    case "cylinder": // MuJoCo: radius, half-height along local z; three.js: along y.
      return new THREE.CylinderGeometry(a, a, 2 * b, 32).rotateX(Math.PI / 2);
    case "ellipsoid":
      return new THREE.SphereGeometry(1, 24, 16).scale(a, b, c);
    case "box":
      return new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
    case "plane": // size 0 means infinite in MuJoCo; three.js's plane is in xy, normal +z.
      return new THREE.PlaneGeometry(a > 0 ? 2 * a : FLOOR_M, b > 0 ? 2 * b : FLOOR_M);
    default:
      return null;
  }
}

function materialFor(g) {
  const [r, gr, b, alpha] = g.rgba;
  if (g.kind === "plane") {
    const map = checkerTexture();
    const [w, h] = [g.size[0] > 0 ? 2 * g.size[0] : FLOOR_M, g.size[1] > 0 ? 2 * g.size[1] : FLOOR_M];
    map.repeat.set(w / 2, h / 2); // one texture = 2 m × 2 m, 1 m squares
    return new THREE.MeshStandardMaterial({ map, roughness: 0.9, metalness: 0.0 });
  }
  const color = new THREE.Color().setRGB(r, gr, b, THREE.SRGBColorSpace);
  const translucent = alpha < 1;
  return new THREE.MeshStandardMaterial({
    color,
    roughness: 0.55,
    metalness: 0.05,
    transparent: translucent,
    opacity: alpha,
    depthWrite: !translucent,
  });
}

const GHOST_SCALE = 1.04;
const ghostMaterial = new THREE.MeshStandardMaterial({
  color: new THREE.Color().setRGB(0.45, 0.95, 0.6, THREE.SRGBColorSpace),
  emissive: new THREE.Color().setRGB(0.05, 0.25, 0.1, THREE.SRGBColorSpace),
  roughness: 0.8,
  transparent: true,
  opacity: 0.25,
  depthWrite: false,
});

/** Position xyz then MuJoCo's quaternion wxyz at `values[offset..offset + 7]`. */
function applyPose(object, values, offset) {
  object.position.set(values[offset], values[offset + 1], values[offset + 2]);
  // MuJoCo wxyz -> three.js xyzw.
  object.quaternion.set(values[offset + 4], values[offset + 5], values[offset + 6], values[offset + 3]);
}

/** The three.js objects of one take, made once, when first shown. */
function buildTake(t) {
  const group = new THREE.Group();
  const meshes = t.geoms.map((g) => {
    const geometry = geometryFor(g);
    if (!geometry) return null;
    const mesh = new THREE.Mesh(geometry, materialFor(g));
    mesh.name = g.name;
    const translucent = g.rgba[3] < 1;
    mesh.castShadow = g.kind !== "plane" && !translucent;
    mesh.receiveShadow = !translucent;
    if (translucent) mesh.renderOrder = 1;
    if (g.pos_in_world_m && g.quat_wxyz) {
      applyPose(mesh, [...g.pos_in_world_m, ...g.quat_wxyz], 0);
    }
    group.add(mesh);
    return mesh;
  });
  const moving = t.moving.map((i) => meshes[i]);
  const ghostGroup = new THREE.Group();
  const ghost = t.robot.map((i) => {
    const g = t.geoms[i];
    const geometry = geometryFor(g);
    if (!geometry) return null;
    // A little larger than the robot, so a ghost that coincides with it shows as a halo.
    geometry.scale(GHOST_SCALE, GHOST_SCALE, GHOST_SCALE);
    const mesh = new THREE.Mesh(geometry, ghostMaterial);
    mesh.name = "ghost " + g.name;
    mesh.renderOrder = 2;
    ghostGroup.add(mesh);
    return mesh;
  });
  group.add(ghostGroup);
  return { group, moving, ghost, ghostGroup };
}

// ---------------------------------------------------------------- camera: follows the pelvis, orbits

const orbit = { azimuth: -Math.PI / 2 + 0.45, elevation: 0.22, distance: 3.6 };
const target = new THREE.Vector3(0, 0, 0.8);

function placeCamera() {
  const { azimuth, elevation, distance } = orbit;
  camera.position.set(
    target.x + distance * Math.cos(elevation) * Math.cos(azimuth),
    target.y + distance * Math.cos(elevation) * Math.sin(azimuth),
    target.z + distance * Math.sin(elevation),
  );
  camera.lookAt(target);
  // The lights move with the robot, so its shadow stays in the shadow camera.
  sun.position.set(target.x + 2.5, target.y - 3.5, target.z + 6);
  sun.target.position.copy(target);
  fill.position.set(target.x - 3, target.y + 2, target.z + 2);
  fill.target.position.copy(target);
}

let drag = null;
canvas.addEventListener("pointerdown", (e) => {
  drag = { x: e.clientX, y: e.clientY, id: e.pointerId };
  canvas.setPointerCapture(e.pointerId);
  canvas.classList.add("dragging");
});
canvas.addEventListener("pointermove", (e) => {
  if (!drag || drag.id !== e.pointerId) return;
  orbit.azimuth -= (e.clientX - drag.x) * 0.008;
  orbit.elevation = Math.min(1.5, Math.max(-0.3, orbit.elevation + (e.clientY - drag.y) * 0.008));
  drag.x = e.clientX;
  drag.y = e.clientY;
  requestDraw();
});
const endDrag = (e) => {
  if (drag && drag.id === e.pointerId) {
    drag = null;
    canvas.classList.remove("dragging");
  }
};
canvas.addEventListener("pointerup", endDrag);
canvas.addEventListener("pointercancel", endDrag);
canvas.addEventListener(
  "wheel",
  (e) => {
    e.preventDefault();
    orbit.distance = Math.min(30, Math.max(0.4, orbit.distance * Math.exp(e.deltaY * 0.0012)));
    requestDraw();
  },
  { passive: false },
);

// ---------------------------------------------------------------- state, UI

let current = null; // { t: take data, built: three.js objects }
const built = new Map();
let playClock = 0; // s of rollout time since the take's first frame, while playing
let lastTick = null;
let drawPending = false;

const ui = {
  take: $("take"),
  play: $("play"),
  scrub: $("scrub"),
  speed: $("speed"),
  ghost: $("ghost"),
  source: $("source"),
  time: $("time"),
  tau: $("tau"),
  mask: $("mask"),
  terms: document.querySelector("#terms tbody"),
};

function fmt(v, digits) {
  return Number.isFinite(v) ? v.toFixed(digits) : String(v);
}

function buildTermRows(t) {
  ui.terms.replaceChildren();
  t.termRows = [];
  if (t.term_names.length === 0) {
    const tr = document.createElement("tr");
    const td = document.createElement("td");
    td.colSpan = 3;
    td.className = "none";
    td.textContent = "no reward terms in this rollout";
    tr.append(td);
    ui.terms.append(tr);
    return;
  }
  const n = t.term_names.length;
  t.termScale = t.term_names.map((_, j) => {
    let m = 0;
    for (let k = 0; k < t.frames; k++) {
      const v = Math.abs(t.termValues[k * n + j]);
      if (Number.isFinite(v) && v > m) m = v;
    }
    return m > 0 ? m : 1;
  });
  t.term_names.forEach((name) => {
    const tr = document.createElement("tr");
    const tdName = document.createElement("td");
    tdName.textContent = name;
    const tdValue = document.createElement("td");
    tdValue.className = "value";
    const tdBar = document.createElement("td");
    tdBar.className = "bar";
    const track = document.createElement("div");
    track.className = "track";
    const fillBar = document.createElement("div");
    fillBar.className = "fill";
    const axis = document.createElement("div");
    axis.className = "axis";
    track.append(fillBar, axis);
    tdBar.append(track);
    tr.append(tdName, tdValue, tdBar);
    ui.terms.append(tr);
    t.termRows.push({ value: tdValue, fill: fillBar });
  });
}

function showFrame(k) {
  const t = current.t;
  const b = current.built;
  const frame = Math.min(t.frames - 1, Math.max(0, Math.round(k)));
  player.frame = frame;
  const nMoving = t.moving.length;
  b.moving.forEach((mesh, j) => {
    if (mesh) applyPose(mesh, t.poses, (frame * nMoving + j) * 7);
  });
  const nRobot = t.robot.length;
  const ghostShown = ui.ghost.checked && t.reference_present[frame];
  b.ghostGroup.visible = ghostShown;
  if (ghostShown) {
    b.ghost.forEach((mesh, j) => {
      if (mesh) applyPose(mesh, t.ghostPoses, (frame * nRobot + j) * 7);
    });
  }
  target.set(t.pelvis[3 * frame], t.pelvis[3 * frame + 1], t.pelvis[3 * frame + 2]);
  ui.scrub.value = String(frame);

  const tNow = t.t_s[frame];
  ui.time.textContent = `t = ${fmt(tNow, 2)} s / ${fmt(t.t_s[t.frames - 1], 2)} s · frame ${frame + 1} of ${t.frames}`;
  if (t.tau_s === null || t.tau_s === undefined) {
    ui.tau.textContent = "τ: none (not released)";
    ui.mask.textContent = "reference: tracked throughout";
    ui.mask.className = "tracking";
  } else if (tNow >= t.tau_s) {
    ui.tau.textContent = `τ = ${fmt(t.tau_s, 2)} s`;
    ui.mask.textContent = "released: t ≥ τ, the reference is masked";
    ui.mask.className = "released";
  } else {
    ui.tau.textContent = `τ = ${fmt(t.tau_s, 2)} s`;
    ui.mask.textContent = `tracking: t < τ (release in ${fmt(t.tau_s - tNow, 2)} s)`;
    ui.mask.className = "tracking";
  }
  const n = t.term_names.length;
  t.termRows.forEach((row, j) => {
    const v = t.termValues[frame * n + j];
    row.value.textContent = fmt(v, 4);
    const w = Number.isFinite(v) ? Math.min(50, (50 * Math.abs(v)) / t.termScale[j]) : 0;
    row.fill.style.width = `${w}%`;
    row.fill.style.left = v < 0 ? `${50 - w}%` : "50%";
    row.fill.className = v < 0 ? "fill neg" : "fill pos";
  });
  requestDraw();
}

function setTake(index) {
  const i = Math.min(takes.length - 1, Math.max(0, Math.round(index)));
  pause();
  if (current) scene.remove(current.built.group);
  const t = takes[i];
  if (!built.has(i)) built.set(i, buildTake(t));
  current = { t, built: built.get(i) };
  scene.add(current.built.group);
  player.take = i;
  player.frames = t.frames;
  ui.take.value = String(i);
  ui.scrub.max = String(t.frames - 1);
  ui.source.textContent = t.source ? `source: ${t.source}` : "";
  buildTermRows(t);
  showFrame(0);
}

function setPlaying(on) {
  player.playing = on;
  ui.play.textContent = on ? "❚❚ Pause" : "▶ Play";
}

function play() {
  if (!current) return;
  const t = current.t;
  if (player.frame >= t.frames - 1) showFrame(0);
  playClock = t.t_s[player.frame] - t.t_s[0];
  lastTick = null;
  setPlaying(true);
  requestDraw();
}

function pause() {
  setPlaying(false);
}

function seek(frame) {
  pause();
  showFrame(frame);
}

function tick(now) {
  drawPending = false;
  if (player.playing && current) {
    const t = current.t;
    if (lastTick !== null) playClock += ((now - lastTick) / 1000) * Number(ui.speed.value);
    lastTick = now;
    const at = t.t_s[0] + playClock;
    let k = player.frame;
    while (k + 1 < t.frames && t.t_s[k + 1] <= at) k++;
    if (k !== player.frame) showFrame(k);
    if (k >= t.frames - 1) pause();
  }
  draw();
  if (player.playing) requestDraw();
}

function requestDraw() {
  if (!drawPending) {
    drawPending = true;
    requestAnimationFrame(tick);
  }
}

function resize() {
  const w = Math.max(1, canvas.clientWidth);
  const h = Math.max(1, canvas.clientHeight);
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  requestDraw();
}

function draw() {
  placeCamera();
  renderer.render(scene, camera);
}

function start() {
  if (!renderer) return;
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.shadowMap.enabled = true;
  renderer.shadowMap.type = THREE.PCFShadowMap;
  if (takes.length === 0) {
    fail("the file holds no rollouts");
    return;
  }
  takes.forEach((t, i) => {
    const o = document.createElement("option");
    o.value = String(i);
    o.textContent = t.title;
    ui.take.append(o);
  });
  ui.take.disabled = takes.length < 2;
  ui.take.addEventListener("change", () => setTake(Number(ui.take.value)));
  ui.play.addEventListener("click", () => (player.playing ? pause() : play()));
  ui.scrub.addEventListener("input", () => seek(Number(ui.scrub.value)));
  ui.ghost.addEventListener("change", () => showFrame(player.frame));
  ui.speed.addEventListener("change", () => {
    playClock = current.t.t_s[player.frame] - current.t.t_s[0];
  });
  window.addEventListener("keydown", (e) => {
    // Form controls handle their own keys (a focused button or slider would act twice).
    if (e.target && ["SELECT", "INPUT", "BUTTON"].includes(e.target.tagName)) return;
    if (e.key === " ") {
      e.preventDefault();
      if (player.playing) pause();
      else play();
    } else if (e.key === "ArrowRight") {
      seek(player.frame + 1);
    } else if (e.key === "ArrowLeft") {
      seek(player.frame - 1);
    }
  });
  new ResizeObserver(resize).observe(canvas);
  setTake(0);
  resize();
  draw();
  player.ready = true;
  if (window.location.hash === "#autoplay") play();
}

try {
  start();
} catch (e) {
  fail(e && e.message ? e.message : e);
}
