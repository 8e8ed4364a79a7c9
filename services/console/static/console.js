// The operator console page: views from /ws/{rid}, commands back. Plain module, no libraries.
const $ = (id) => document.getElementById(id);
const state = { op: null, cred: null, ws: null, rid: null, holder: null, mode: null,
  keys: new Set(), gripper: 0, pose: [0, 0, 0], yaw: 0, handover: null, wrench: [],
  frameAge: [], xr: null, sent: 0 };
window.pnrConsole = state; // for tests and the curious

const CAM = ["cam-head", "cam-gripper"];
const KEY_SPEED = 0.15, YAW_SPEED = 0.8; // m/s, rad/s of the virtual controller

async function login(ev) {
  ev?.preventDefault();
  const op = $("op").value.trim(), token = $("token").value;
  const cred = `${op}:${token}`;
  const r = await fetch("/api/whoami", { headers: { Authorization: `Bearer ${cred}` } });
  if (!r.ok) { $("login-error").textContent = "wrong operator or token"; return; }
  const me = await r.json();
  Object.assign(state, { op: me.operator, cred });
  sessionStorage.setItem("pnr-cred", cred);
  $("login").hidden = true; $("desk").hidden = false;
  $("whoami").textContent = `operator ${me.operator}`;
  $("robot").replaceChildren(...me.robots.map((rid) => new Option(rid, rid)));
  $("robot").onchange = () => connect($("robot").value);
  connect(me.robots[0]);
}

function connect(rid) {
  state.ws?.close();
  state.rid = rid;
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws/${rid}?auth=${encodeURIComponent(state.cred)}`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { $("link").textContent = `live: ${rid}`; };
  ws.onclose = (e) => { $("link").textContent = `offline (${e.reason || e.code})`;
    if (state.ws === ws) setTimeout(() => connect(rid), 1000); };
  ws.onmessage = (e) => (typeof e.data === "string" ? onEvent(JSON.parse(e.data)) : onFrame(e.data));
  state.ws = ws;
}

function send(doc) { if (state.ws?.readyState === 1) { state.ws.send(JSON.stringify(doc)); state.sent++; } }

function onFrame(buf) {
  const view = new DataView(buf);
  const cam = view.getUint8(0), stamp = view.getBigUint64(1);
  const img = $(CAM[cam]);
  const old = img.src;
  img.src = URL.createObjectURL(new Blob([buf.slice(9)], { type: "image/jpeg" }));
  if (old) URL.revokeObjectURL(old);
  const age = Date.now() - Number(stamp / 1000000n);
  state.frameAge.push(age); if (state.frameAge.length > 200) state.frameAge.shift();
  state.frames = (state.frames || 0) + 1;
  if (cam === 0) $("frame-age").textContent = `frame age ${age} ms`;
}

function onEvent(ev) {
  switch (ev.type) {
    case "status": $("status").textContent =
      `mode ${ev.mode}  clock ${ev.clock}\nowner ${ev.owner ?? "none"}\n` +
      `rejected commands ${ev.rejected_commands}\nfaults ${ev.faults.join(", ") || "none"}`; break;
    case "control": state.holder = ev.holder; state.mode = ev.mode; state.yours = ev.yours; showControl(); break;
    case "wrench": state.wrench.push(ev); if (state.wrench.length > 200) state.wrench.shift(); drawWrench(); break;
    case "handover": state.handover = ev; showInbox(); break;
    case "handover_closed": state.handover = null; showInbox(); break;
    case "recovery": { const li = document.createElement("li");
      const evidence = Object.entries(ev.evidence || {}).map(([k, v]) =>
        `${k}=${typeof v === "number" ? +v.toFixed(3) : v}`).join(", ");
      li.textContent = `${ev.kind} ${ev.stage ?? ""} ${ev.state}: ${ev.message}` +
        (evidence ? ` [${evidence}]` : "");
      $("timeline").append(li); break; }
    case "refused": $("refused").textContent = `refused ${ev.command ?? ""}: ${ev.reason}`; break;
    case "hello": $("refused").textContent = ""; break;
  }
}

function showControl() {
  const mine = state.yours;
  const el = $("control");
  el.textContent = state.holder ? `${state.holder} holds it (${state.mode})${state.holder === state.op && !mine ? " in another tab" : ""}` : "nobody holds the robot";
  el.className = "pill " + (mine ? "mine" : state.holder ? "other" : "");
}

function showInbox() {
  const h = state.handover, box = $("inbox");
  if (!h) { box.innerHTML = '<p class="dim">no handover waiting</p>'; return; }
  const div = document.createElement("div"); div.className = "handover";
  const ev = Object.entries(h.evidence || {}).map(([k, v]) => `${k}=${v}`).join(", ");
  div.innerHTML = `<b>${h.stage}</b>: <span></span><br><small></small><br>`;
  div.querySelector("span").textContent = h.why;
  div.querySelector("small").textContent = ev;
  const btn = (label, doc) => { const b = document.createElement("button"); b.textContent = label;
    b.onclick = () => send(doc); div.append(b); };
  if (!h.taken_by) btn("Accept", { type: "accept", handover_id: h.handover_id });
  else if (h.taken_by === state.op) {
    btn("Finished: success", { type: "finish", outcome: "success" });
    btn("Finished: failure", { type: "finish", outcome: "failure" });
    btn("Hand back at press", { type: "handback", stage: "press" });
    btn("Hand back at place", { type: "handback", stage: "place" });
  } else div.append(`taken by ${h.taken_by}`);
  box.replaceChildren(div);
}

function drawWrench() {
  const c = $("wrench"), g = c.getContext("2d"), w = state.wrench;
  g.clearRect(0, 0, c.width, c.height);
  const colors = ["#f66", "#6f6", "#66f"], mid = c.height / 2, scale = mid / 40; // +-40 N
  for (let axis = 0; axis < 3; axis++) {
    g.strokeStyle = colors[axis]; g.beginPath();
    w.forEach((s, i) => g.lineTo((i / 200) * c.width, mid - s.force[axis] * scale));
    g.stroke();
  }
  g.fillStyle = "#aaa"; g.fillText("wrist force x/y/z, +-40 N", 6, 12);
}

// -------------------------------------------------------------- keyboard and gamepad teleop
const MOVE = { w: [0, 1], s: [0, -1], a: [1, 1], d: [1, -1], r: [2, 1], f: [2, -1] };
addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT") return;
  const k = e.key.toLowerCase();
  if (k === "g" && !e.repeat) state.gripper = state.gripper > 0.5 ? 0 : 1;
  state.keys.add(k);
});
addEventListener("keyup", (e) => state.keys.delete(e.key.toLowerCase()));
addEventListener("blur", () => state.keys.clear());

function quatYaw(yaw) { return [Math.cos(yaw / 2), 0, 0, Math.sin(yaw / 2)]; }

let lastTick = performance.now();
setInterval(() => {
  const now = performance.now(), dt = Math.min((now - lastTick) / 1000, 0.1); lastTick = now;
  if (!state.yours || state.xr) return;
  let engage = false;
  for (const [k, [axis, sign]] of Object.entries(MOVE)) {
    if (state.keys.has(k)) { state.pose[axis] += sign * KEY_SPEED * dt; engage = true; }
  }
  if (state.keys.has("q")) { state.yaw += YAW_SPEED * dt; engage = true; }
  if (state.keys.has("e")) { state.yaw -= YAW_SPEED * dt; engage = true; }
  let trigger = state.gripper;
  const pad = navigator.getGamepads?.().find((p) => p);
  if (pad) {
    const dead = (v) => (Math.abs(v) < 0.15 ? 0 : v);
    const [lx, ly, rx, ry] = pad.axes.map(dead);
    state.pose[0] -= ly * KEY_SPEED * dt; state.pose[1] -= lx * KEY_SPEED * dt;
    state.pose[2] -= ry * KEY_SPEED * dt; state.yaw -= rx * YAW_SPEED * dt;
    engage = engage || !!pad.buttons[4]?.pressed;
    trigger = Math.max(trigger, pad.buttons[7]?.value ?? 0);
  }
  if (!engage) { state.pose = [0, 0, 0]; state.yaw = 0; } // the clutch re-anchors anyway
  send({ type: "vr", frame: "base", engage, trigger, grip: engage ? 1 : 0,
    pose: { position: state.pose, orientation: quatYaw(state.yaw) } });
}, 20);

$("start").onclick = () => send({ type: "start" });
$("stop-ok").onclick = () => send({ type: "stop", outcome: "success" });
$("stop-fail").onclick = () => send({ type: "stop", outcome: "failure" });
$("mark").onclick = () => send({ type: "mark" });
$("login").onsubmit = login;

// -------------------------------------------------------------- WebXR
// The head image as a screen before the operator, the gripper image below it; the right
// controller's grip pose (local-floor), squeeze = clutch, trigger = gripper, A start/stop.
async function setupXR() {
  if (!navigator.xr || !(await navigator.xr.isSessionSupported("immersive-vr"))) return;
  $("enter-vr").disabled = false;
  $("enter-vr").onclick = enterVR;
}

async function enterVR() {
  const session = await navigator.xr.requestSession("immersive-vr", { optionalFeatures: ["local-floor"] });
  const canvas = document.createElement("canvas");
  const gl = canvas.getContext("webgl", { xrCompatible: true });
  await gl.makeXRCompatible?.();
  session.updateRenderState({ baseLayer: new XRWebGLLayer(session, gl) });
  let ref;
  try { ref = await session.requestReferenceSpace("local-floor"); }
  catch { ref = await session.requestReferenceSpace("local"); }
  const screen = makeScreen(gl);
  state.xr = session;
  let buttonsBefore = [];
  session.addEventListener("end", () => { state.xr = null; });
  const onFrame = (_t, frame) => {
    session.requestAnimationFrame(onFrame);
    const layer = session.renderState.baseLayer;
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
    gl.clearColor(0.05, 0.05, 0.05, 1); gl.clear(gl.COLOR_BUFFER_BIT);
    const viewer = frame.getViewerPose(ref);
    if (viewer) for (const view of viewer.views) {
      const vp = layer.getViewport(view); gl.viewport(vp.x, vp.y, vp.width, vp.height);
      screen.draw($("cam-head"), -0.9, 0.9, 0.05, 0.9); // x0, x1, y0, y1 in clip space
      screen.draw($("cam-gripper"), -0.4, 0.4, -0.75, -0.05);
    }
    for (const src of session.inputSources) {
      if (src.handedness !== "right" || !src.gripSpace || !src.gamepad) continue;
      const pose = frame.getPose(src.gripSpace, ref);
      if (!pose) continue;
      const b = src.gamepad.buttons, p = pose.transform.position, o = pose.transform.orientation;
      const pressed = (i) => !!b[i]?.pressed && !buttonsBefore[i];
      if (pressed(4)) send(state.mode === "session" ? { type: "stop", outcome: "success" } : { type: "start" });
      if (pressed(5)) send({ type: "stop", outcome: "failure" });
      buttonsBefore = b.map((x) => x.pressed);
      if (!state.yours) continue;
      send({ type: "vr", frame: "xr", engage: !!b[1]?.pressed, trigger: b[0]?.value ?? 0,
        grip: b[1]?.value ?? 0, pose: { position: [p.x, p.y, p.z], orientation: [o.w, o.x, o.y, o.z] } });
    }
  };
  session.requestAnimationFrame(onFrame);
}

function makeScreen(gl) {
  const vs = "attribute vec2 a; attribute vec2 t; varying vec2 v; void main(){ v=t; gl_Position=vec4(a,0.,1.); }";
  const fs = "precision mediump float; varying vec2 v; uniform sampler2D s; void main(){ gl_FragColor=texture2D(s,v); }";
  const prog = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const sh = gl.createShader(type); gl.shaderSource(sh, src); gl.compileShader(sh); gl.attachShader(prog, sh);
  }
  gl.linkProgram(prog);
  const buf = gl.createBuffer(), tex = gl.createTexture();
  return { draw(img, x0, x1, y0, y1) {
    if (!img.complete || !img.naturalWidth) return;
    gl.useProgram(prog);
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, img);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([x0, y0, 0, 1, x1, y0, 1, 1, x0, y1, 0, 0, x1, y1, 1, 0]), gl.STREAM_DRAW);
    const a = gl.getAttribLocation(prog, "a"), t = gl.getAttribLocation(prog, "t");
    gl.enableVertexAttribArray(a); gl.vertexAttribPointer(a, 2, gl.FLOAT, false, 16, 0);
    gl.enableVertexAttribArray(t); gl.vertexAttribPointer(t, 2, gl.FLOAT, false, 16, 8);
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
  } };
}

setupXR();
const saved = sessionStorage.getItem("pnr-cred");
if (saved) { const [op, ...rest] = saved.split(":"); $("op").value = op; $("token").value = rest.join(":"); login(); }
