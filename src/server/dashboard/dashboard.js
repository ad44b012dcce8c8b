// The dojo dashboard. It calls dojo.v1.DojoService over gRPC-Web, like any other client: the
// page loads the API's own proto (served by dojo serve) into protobuf.js and frames messages
// itself, so there is no second API and no build step. Nothing here is trusted by the server;
// it checks the token and validates every request as for grpcurl or the Python client.
"use strict";

/** Path prefix of the service's methods. */
const SERVICE = "/dojo.v1.DojoService/";
/** States after which a job never trains again. */
const TERMINAL = new Set(["JOB_STATE_SUCCEEDED", "JOB_STATE_STOPPED", "JOB_STATE_FAILED"]);
/** gRPC status names by code, for messages. */
const CODES = ["OK", "CANCELLED", "UNKNOWN", "INVALID_ARGUMENT", "DEADLINE_EXCEEDED",
  "NOT_FOUND", "ALREADY_EXISTS", "PERMISSION_DENIED", "RESOURCE_EXHAUSTED",
  "FAILED_PRECONDITION", "ABORTED", "OUT_OF_RANGE", "UNIMPLEMENTED", "INTERNAL",
  "UNAVAILABLE", "DATA_LOSS", "UNAUTHENTICATED"];
/** One colour a selected job (matplotlib's first ones: distinct, and known to the tests). */
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
/** Jobs followed at once. Over plaintext HTTP/1.1 a browser opens at most 6 connections to a
 * host and every live StreamMetrics holds one, so more would starve ListJobs. */
const MAX_CURVES = COLORS.length;
/** How often the jobs table is refreshed, in ms. */
const REFRESH_MS = 1500;

/** The parsed proto: message types and the service's methods. */
let root = null;
/** The bearer token, kept for this tab only. */
let token = sessionStorage.getItem("dojo-token") || "";
/** Jobs of the last ListJobs. */
let jobs = [];
/** Selected jobs by id: colour, points, and the stream's abort controller. */
const curves = new Map();
/** Algorithms of ListAlgorithms, by name. */
let algorithms = new Map();
/** Environments of ListEnvironments, by id. */
let environments = new Map();

/** A failed call: the gRPC status code and message (from grpc-status / grpc-message). */
class RpcError extends Error {
  constructor(code, message) {
    super(`${CODES[code] ?? `status ${code}`}: ${message}`);
    this.code = code;
  }
}

const $ = (id) => document.getElementById(id);

/** A gRPC-Web data frame: flag 0, 4-byte big-endian length, the message. */
function frame(bytes) {
  const out = new Uint8Array(5 + bytes.length);
  new DataView(out.buffer).setUint32(1, bytes.length);
  out.set(bytes, 5);
  return out;
}

/** The status in `get`'s grpc-status and grpc-message (percent-encoded), or null if none. */
function statusFrom(get) {
  const code = get("grpc-status");
  if (code === null || code === undefined) return null;
  let message = get("grpc-message") || "";
  try {
    message = decodeURIComponent(message);
  } catch {
    // Not percent-encoding after all: show it as sent.
  }
  return { code: Number(code), message };
}

/** The trailers frame's "name: value\r\n" lines as a map of lower-case names. */
function parseTrailers(bytes) {
  const map = new Map();
  for (const line of new TextDecoder().decode(bytes).split("\r\n")) {
    const colon = line.indexOf(":");
    if (colon > 0) map.set(line.slice(0, colon).trim().toLowerCase(), line.slice(colon + 1).trim());
  }
  return map;
}

/** Calls `method` with `request` (a plain object) and yields its replies as plain objects;
 * throws RpcError for a non-OK status, ends quietly when `signal` aborts. */
async function* call(method, request, signal) {
  const rpc = root.lookupService("dojo.v1.DojoService").methods[method];
  const requestType = rpc.resolvedRequestType;
  const replyType = rpc.resolvedResponseType;
  const headers = { "content-type": "application/grpc-web+proto", "x-grpc-web": "1" };
  if (token) headers.authorization = `Bearer ${token}`;
  let response;
  try {
    response = await fetch(SERVICE + method, {
      method: "POST",
      headers,
      body: frame(requestType.encode(requestType.fromObject(request)).finish()),
      signal,
    });
  } catch (e) {
    if (signal?.aborted) return;
    throw new RpcError(14, `cannot reach the server: ${e.message}`);
  }
  // A call refused before any reply (a missing token, a bad argument) is trailers-only: its
  // status comes in the headers.
  const head = statusFrom((name) => response.headers.get(name));
  if (head && head.code !== 0) throw new RpcError(head.code, head.message);
  if (!response.ok) throw new RpcError(2, `HTTP ${response.status} ${response.statusText}`);
  const reader = response.body.getReader();
  let buffer = new Uint8Array(0);
  try {
    for (;;) {
      while (buffer.length >= 5) {
        const length = new DataView(buffer.buffer, buffer.byteOffset, 5).getUint32(1);
        if (buffer.length < 5 + length) break;
        const flag = buffer[0];
        const data = buffer.slice(5, 5 + length);
        buffer = buffer.slice(5 + length);
        if (flag & 0x80) {
          const trailers = parseTrailers(data);
          const status = statusFrom((name) => trailers.get(name) ?? null);
          if (!status) throw new RpcError(2, "the trailers carry no grpc-status");
          if (status.code !== 0) throw new RpcError(status.code, status.message);
          return;
        }
        yield replyType.toObject(replyType.decode(data), {
          longs: Number, enums: String, defaults: true, oneofs: true,
        });
      }
      let chunk;
      try {
        chunk = await reader.read();
      } catch (e) {
        if (signal?.aborted) return;
        throw new RpcError(14, `connection lost: ${e.message}`);
      }
      if (chunk.done) {
        if (head) return; // trailers-only OK
        throw new RpcError(14, "the reply ended without a gRPC status");
      }
      const joined = new Uint8Array(buffer.length + chunk.value.length);
      joined.set(buffer);
      joined.set(chunk.value, buffer.length);
      buffer = joined;
    }
  } finally {
    reader.cancel().catch(() => {});
  }
}

/** Calls a unary method and returns its one reply. */
async function unary(method, request) {
  let reply = null;
  for await (const message of call(method, request)) reply = message;
  if (reply === null) throw new RpcError(13, `${method} sent no reply`);
  return reply;
}

// google.protobuf.Value and Struct to and from plain JSON values.
function fromValue(v) {
  switch (v?.kind) {
    case "numberValue": return v.numberValue;
    case "stringValue": return v.stringValue;
    case "boolValue": return v.boolValue;
    case "structValue": return fromStruct(v.structValue);
    case "listValue": return (v.listValue.values || []).map(fromValue);
    default: return null;
  }
}
function fromStruct(s) {
  const out = {};
  for (const [k, v] of Object.entries(s?.fields || {})) out[k] = fromValue(v);
  return out;
}
function toValue(x) {
  if (x === null) return { nullValue: 0 };
  if (Array.isArray(x)) return { listValue: { values: x.map(toValue) } };
  switch (typeof x) {
    case "number": return { numberValue: x };
    case "string": return { stringValue: x };
    case "boolean": return { boolValue: x };
    default: return { structValue: { fields: toValueMap(x) } };
  }
}
function toValueMap(object) {
  return Object.fromEntries(Object.entries(object).map(([k, v]) => [k, toValue(v)]));
}

/** Shows `text` as the page's error (null clears it). */
function showError(text) {
  $("error").hidden = !text;
  $("error").textContent = text || "";
}
/** Shows `text` as a passing notice. */
function showNotice(text) {
  $("notice").hidden = !text;
  $("notice").textContent = text || "";
}

const fmt = (x, digits = 1) => (x === null || x === undefined ? "–" : x.toFixed(digits));

/** Creates an element with a class and text (text, never HTML: names and labels are data). */
function el(tag, text, className) {
  const e = document.createElement(tag);
  if (text !== undefined) e.textContent = text;
  if (className) e.className = className;
  return e;
}

/** Asks for every job (all pages) and redraws the table; on failure the table is empty and
 * the error says why. */
async function refreshJobs() {
  try {
    const all = [];
    let pageToken = "";
    do {
      const page = await unary("ListJobs", { pageSize: 100, pageToken });
      all.push(...page.jobs);
      pageToken = page.nextPageToken;
    } while (pageToken);
    jobs = all;
    showError(null);
  } catch (e) {
    jobs = [];
    showError(`Cannot list jobs: ${e.message}` +
      (e.code === 16 ? " (enter the server's --token above)" : ""));
  }
  renderJobs();
}

/** The table's rows by job id. A row is made once and then updated in place, so a click or a
 * hover that lands during a refresh is not lost to a rebuilt row. */
const rows = new Map();

/** Makes a job's row: its cells, filled by `updateRow`. */
function makeRow(id) {
  const row = el("tr");
  row.dataset.job = id;
  const pick = el("input");
  pick.type = "checkbox";
  pick.className = "pick";
  pick.addEventListener("change", () => toggleCurve(id, pick));
  const pickCell = el("td");
  pickCell.append(pick);
  const bar = el("div", undefined, "bar");
  const fill = el("div", undefined, "fill");
  const steps = el("span", undefined, "steps");
  bar.append(fill, steps);
  const progress = el("td", undefined, "progress");
  progress.append(bar);
  const cells = {
    pick, fill, steps,
    name: el("td"), what: el("td"), state: el("td"), mean: el("td", undefined, "num mean"),
    eval: el("td", undefined, "num eval"), labels: el("td", undefined, "labels"),
    actions: el("td", undefined, "actions"), actionsFor: null,
  };
  row.append(pickCell, el("td", id, "id"), cells.name, cells.what, cells.state, progress,
    cells.mean, cells.eval, cells.labels, cells.actions);
  return { row, cells };
}

/** Sets an element's text only when it changed, so unchanged cells are left alone. */
function setText(element, text) {
  if (element.textContent !== text) element.textContent = text;
}

/** Brings a row up to date with the job. */
function updateRow({ cells }, job) {
  const id = job.jobId;
  const spec = job.spec || {};
  cells.pick.checked = curves.has(id);
  setText(cells.name, spec.name || "");
  setText(cells.what, `${spec.envId} · ${spec.algo}`);
  setText(cells.state, job.state.replace("JOB_STATE_", ""));
  cells.state.className = `state state-${job.state}`;
  const total = spec.totalSteps || 0;
  cells.fill.style.width = `${total ? Math.min(100, (100 * job.stepsDone) / total) : 0}%`;
  setText(cells.steps, `${job.stepsDone} / ${total}`);
  setText(cells.mean, fmt(job.mean_100));
  const ev = job.lastEvaluation;
  setText(cells.eval, ev ? `${fmt(ev.meanReturn)} ± ${fmt(ev.stdReturn)} at ${ev.totalSteps}` : "–");
  // Sorted by key: a protobuf map has no order, and rows should not shuffle between refreshes.
  const labels = Object.entries(spec.labels || {}).sort(([a], [b]) => (a < b ? -1 : a > b ? 1 : 0));
  setText(cells.labels, labels.map(([k, v]) => `${k}=${v}`).join(", "));
  // The buttons are remade only when what they can do changes.
  const actionsFor = TERMINAL.has(job.state) ? `ended ${job.reason}` : job.state;
  if (cells.actionsFor === actionsFor) return;
  cells.actionsFor = actionsFor;
  const watch = el("button", "Watch", "watch");
  watch.title = "play an episode of the job's latest policy below";
  watch.addEventListener("click", () => watchEpisode(id));
  cells.actions.replaceChildren(watch);
  if (!TERMINAL.has(job.state)) {
    const paused = job.state === "JOB_STATE_PAUSED";
    const pause = el("button", paused ? "Resume" : "Pause", paused ? "resume" : "pause");
    pause.addEventListener("click", () => control(paused ? "ResumeJob" : "PauseJob", id));
    const stop = el("button", "Stop", "stop");
    stop.addEventListener("click", () => control("StopJob", id));
    cells.actions.append(pause, stop);
  } else if (job.reason) {
    cells.actions.append(el("span", job.reason, "reason"));
  }
}

/** Shows the last ListJobs in the table, in its order. */
function renderJobs() {
  const body = $("jobs").tBodies[0];
  $("no-jobs").hidden = jobs.length > 0;
  const listed = new Set(jobs.map((job) => job.jobId));
  for (const [id, entry] of rows) {
    if (!listed.has(id)) {
      entry.row.remove();
      rows.delete(id);
    }
  }
  let previous = null;
  for (const job of jobs) {
    let entry = rows.get(job.jobId);
    if (!entry) {
      entry = makeRow(job.jobId);
      rows.set(job.jobId, entry);
    }
    updateRow(entry, job);
    // Moved only when out of place: a moved row keeps its elements.
    const expected = previous ? previous.nextSibling : body.firstChild;
    if (expected !== entry.row) body.insertBefore(entry.row, expected);
    previous = entry.row;
  }
}

/** Stops, pauses or resumes a job, then refreshes. */
async function control(method, jobId) {
  try {
    const job = await unary(method, { jobId });
    showNotice(`${jobId}: ${job.state.replace("JOB_STATE_", "")}`);
  } catch (e) {
    showError(`${method} ${jobId}: ${e.message}`);
  }
  await refreshJobs();
}

/** Starts or stops following a job's curve as its checkbox says. */
function toggleCurve(jobId, checkbox) {
  if (!checkbox.checked) {
    curves.get(jobId)?.abort.abort();
    curves.delete(jobId);
    draw();
    return;
  }
  if (curves.size >= MAX_CURVES) {
    checkbox.checked = false;
    showNotice(`At most ${MAX_CURVES} curves at once: untick one first.`);
    return;
  }
  const used = new Set([...curves.values()].map((c) => c.color));
  const curve = {
    color: COLORS.find((c) => !used.has(c)),
    episodes: [], // [steps, return, mean of 100]
    evaluations: [], // [steps, mean, std]
    lastSequence: 0,
    abort: new AbortController(),
  };
  curves.set(jobId, curve);
  follow(jobId, curve);
  draw();
}

/** Reads the job's StreamMetrics into `curve` until the job ends or the curve is unticked;
 * a broken stream resumes after its last sequence. */
async function follow(jobId, curve) {
  const { signal } = curve.abort;
  while (!signal.aborted) {
    try {
      const events = call("StreamMetrics", { jobId, afterSequence: curve.lastSequence }, signal);
      for await (const event of events) {
        curve.lastSequence = event.sequence;
        if (event.event === "episode") {
          const e = event.episode;
          curve.episodes.push([e.totalSteps, e.episodeReturn, e.mean_100]);
        } else if (event.event === "evaluation") {
          const e = event.evaluation;
          curve.evaluations.push([e.totalSteps, e.meanReturn, e.stdReturn]);
        }
        scheduleDraw();
      }
      return; // the job ended: its history is complete
    } catch (e) {
      if (signal.aborted) return;
      curve.error = e.message;
      scheduleDraw();
      await new Promise((resolve) => setTimeout(resolve, 2000));
    }
  }
}

let drawPending = false;
/** Redraws at the next frame, once however many events arrived. */
function scheduleDraw() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => {
    drawPending = false;
    draw();
  });
}

/** Draws the selected jobs' curves on one pair of axes: steps against return. */
function draw() {
  const canvas = $("curves");
  const g = canvas.getContext("2d");
  const W = canvas.width;
  const H = canvas.height;
  const pad = { left: 64, right: 28, top: 14, bottom: 36 };
  g.fillStyle = "#fff";
  g.fillRect(0, 0, W, H);
  const legend = $("legend");
  legend.replaceChildren();
  let xMax = 0;
  let yMin = Infinity;
  let yMax = -Infinity;
  for (const [jobId, c] of curves) {
    for (const [x, y, m] of c.episodes) {
      xMax = Math.max(xMax, x);
      yMin = Math.min(yMin, y, m);
      yMax = Math.max(yMax, y, m);
    }
    for (const [x, y, s] of c.evaluations) {
      xMax = Math.max(xMax, x);
      yMin = Math.min(yMin, y - s);
      yMax = Math.max(yMax, y + s);
    }
    const item = el("li");
    item.dataset.job = jobId;
    const swatch = el("span", undefined, "swatch");
    swatch.style.background = c.color;
    const job = jobs.find((j) => j.jobId === jobId);
    const what = job ? ` ${job.spec.name || ""} (${job.spec.algo} on ${job.spec.envId})` : "";
    item.append(swatch, `${jobId}${what}: ${c.episodes.length} episodes`);
    if (c.error) item.append(el("span", ` (${c.error}; retrying)`, "hint"));
    legend.append(item);
  }
  g.strokeStyle = "#888";
  g.lineWidth = 1;
  g.strokeRect(pad.left, pad.top, W - pad.left - pad.right, H - pad.top - pad.bottom);
  g.fillStyle = "#555";
  g.font = "12px system-ui, sans-serif";
  if (!Number.isFinite(yMin)) {
    g.fillText(curves.size ? "waiting for the first episode..." :
      "tick jobs in the table to see their learning curves", pad.left + 12, pad.top + 24);
    return;
  }
  if (yMax - yMin < 1e-9) {
    yMin -= 1;
    yMax += 1;
  }
  const span = yMax - yMin;
  yMin -= 0.05 * span;
  yMax += 0.05 * span;
  xMax = Math.max(xMax, 1);
  const sx = (x) => pad.left + (x / xMax) * (W - pad.left - pad.right);
  const sy = (y) => H - pad.bottom - ((y - yMin) / (yMax - yMin)) * (H - pad.top - pad.bottom);
  // Axis labels: five ticks a side, the extremes included.
  g.textAlign = "right";
  for (let i = 0; i <= 4; i++) {
    const y = yMin + (i / 4) * (yMax - yMin);
    g.fillText(y.toFixed(Math.abs(yMax - yMin) < 10 ? 2 : 0), pad.left - 6, sy(y) + 4);
  }
  g.textAlign = "center";
  for (let i = 0; i <= 4; i++) {
    const x = (i / 4) * xMax;
    g.fillText(Math.round(x).toString(), sx(x), H - pad.bottom + 16);
  }
  g.fillText("environment steps", (pad.left + W - pad.right) / 2, H - 4);
  g.save();
  g.translate(14, (pad.top + H - pad.bottom) / 2);
  g.rotate(-Math.PI / 2);
  g.fillText("return", 0, 0);
  g.restore();
  g.textAlign = "left";
  for (const c of curves.values()) {
    const line = (points, index, width, alpha) => {
      g.globalAlpha = alpha;
      g.strokeStyle = c.color;
      g.lineWidth = width;
      g.beginPath();
      points.forEach((p, i) => (i ? g.lineTo(sx(p[0]), sy(p[index])) : g.moveTo(sx(p[0]), sy(p[index]))));
      g.stroke();
      g.globalAlpha = 1;
    };
    line(c.episodes, 1, 1, 0.3);
    line(c.episodes, 2, 2.5, 1);
    g.fillStyle = c.color;
    for (const [x, y, s] of c.evaluations) {
      g.fillRect(sx(x) - 1, sy(y + s), 2, sy(y - s) - sy(y + s));
      g.beginPath();
      g.arc(sx(x), sy(y), 4, 0, 2 * Math.PI);
      g.fill();
    }
  }
}

/** The episode on the canvas: the job, its frames and the seed they were played with.
 * `generation` tells a superseded RenderEpisode reply (another Watch was pressed) from the
 * current one; `stepsAt` is the job's step count when it was asked for. */
const player = { jobId: null, reply: null, seed: 0, startedAt: 0, generation: 0, stepsAt: 0 };
/** Longest side of the episode canvas, in pixels. */
const EPISODE_SIDE = 480;
/** How long the last frame stays before the episode plays again, in ms. */
const EPISODE_HOLD_MS = 1000;

/** Asks the server for an episode of the job's latest policy and plays it. */
async function watchEpisode(jobId) {
  const generation = ++player.generation;
  const seed = player.jobId === jobId ? player.seed + 1 : 0;
  const stepsAt = jobs.find((j) => j.jobId === jobId)?.stepsDone ?? 0;
  $("episode-caption").textContent = `Rendering an episode of ${jobId}...`;
  try {
    const reply = await unary("RenderEpisode", {
      jobId, seed, policy: "POLICY_CHOICE_CURRENT", format: "RENDER_FORMAT_FRAMES",
    });
    if (generation !== player.generation) return;
    if (!reply.frames.length) throw new Error("the reply has no frames");
    Object.assign(player, { jobId, reply, seed, stepsAt, startedAt: performance.now() });
    const view = reply.frames[0];
    const aspect = (view.yMax - view.yMin) / (view.xMax - view.xMin);
    const canvas = $("episode");
    canvas.width = aspect > 1 ? Math.round(EPISODE_SIDE / aspect) : EPISODE_SIDE;
    canvas.height = aspect > 1 ? EPISODE_SIDE : Math.round(EPISODE_SIDE * aspect);
    canvas.dataset.job = jobId;
    requestAnimationFrame(() => playFrame(generation));
  } catch (e) {
    if (generation !== player.generation) return;
    player.jobId = null;
    $("episode-caption").textContent = `Cannot render ${jobId}: ${e.message}`;
  }
}

/** Draws the frame due now; after the last one, plays the next episode (a newer policy) or
 * this one again. */
function playFrame(generation) {
  if (generation !== player.generation) return;
  const { reply } = player;
  const elapsed = performance.now() - player.startedAt;
  const index = Math.min(reply.frames.length - 1, Math.floor(elapsed / (1000 * reply.dt)));
  drawFrame($("episode"), reply.frames[index]);
  $("episode").dataset.frame = String(index);
  const policy = reply.randomPolicy ? "a random policy" : `the policy of step ${reply.policyStep}`;
  const end = reply.terminated ? "terminated" : reply.truncated ? "truncated" : "ended";
  setText($("episode-caption"), `${player.jobId} on ${reply.envId}, ${policy}, seed ` +
    `${player.seed}: return ${fmt(reply.episodeReturn)} in ${reply.steps} steps (${end}); ` +
    `frame ${index} of ${reply.frames.length - 1}`);
  if (elapsed < 1000 * reply.dt * reply.frames.length + EPISODE_HOLD_MS) {
    requestAnimationFrame(() => playFrame(generation));
    return;
  }
  const job = jobs.find((j) => j.jobId === player.jobId);
  if (job && job.stepsDone > player.stepsAt) {
    watchEpisode(player.jobId);
  } else {
    player.startedAt = performance.now();
    requestAnimationFrame(() => playFrame(generation));
  }
}

/** 0xRRGGBBAA as a CSS colour. */
function rgba(color) {
  const c = color >>> 0;
  return `rgba(${c >>> 24}, ${(c >>> 16) & 255}, ${(c >>> 8) & 255}, ${(c & 255) / 255})`;
}

/** Draws a Frame's shapes, back to front, with its view rectangle filling the canvas. */
function drawFrame(canvas, frame) {
  const g = canvas.getContext("2d");
  const scale = canvas.width / (frame.xMax - frame.xMin);
  const sx = (x) => (x - frame.xMin) * scale;
  const sy = (y) => (frame.yMax - y) * (canvas.height / (frame.yMax - frame.yMin));
  g.fillStyle = rgba(frame.background);
  g.fillRect(0, 0, canvas.width, canvas.height);
  for (const shape of frame.shapes) {
    g.fillStyle = g.strokeStyle = rgba(shape.color);
    g.beginPath();
    if (shape.geometry === "polygon") {
      const xy = shape.polygon.xy;
      for (let i = 0; i + 1 < xy.length; i += 2) {
        if (i) g.lineTo(sx(xy[i]), sy(xy[i + 1]));
        else g.moveTo(sx(xy[i]), sy(xy[i + 1]));
      }
      g.closePath();
      g.fill();
    } else if (shape.geometry === "circle") {
      const c = shape.circle;
      g.arc(sx(c.x), sy(c.y), c.radius * scale, 0, 2 * Math.PI);
      g.fill();
    } else if (shape.geometry === "line") {
      const l = shape.line;
      g.lineWidth = Math.max(1, l.width * scale);
      g.lineCap = "round";
      g.moveTo(sx(l.x0), sy(l.y0));
      g.lineTo(sx(l.x1), sy(l.y1));
      g.stroke();
    }
  }
}

/** Fills the form's environment and algorithm choices, and the preset of the pair. */
async function loadChoices() {
  try {
    const [envs, algos] = await Promise.all([
      unary("ListEnvironments", {}), unary("ListAlgorithms", {}),
    ]);
    const fill = (select, names) => {
      const keep = select.value;
      select.replaceChildren(...names.map((n) => {
        const option = el("option", n);
        option.value = n;
        return option;
      }));
      if (names.includes(keep)) select.value = keep;
    };
    environments = new Map(envs.environments.map((e) => [e.id, e]));
    fill($("env"), [...environments.keys()]);
    algorithms = new Map(algos.algorithms.map((a) => [a.name, a]));
    fill($("algo"), [...algorithms.keys()]);
    showPreset();
    return true;
  } catch (e) {
    $("preset").textContent = `Cannot list environments and algorithms: ${e.message}`;
    return false;
  }
}

/** Shows the chosen algorithm's defaults and its preset for the chosen environment, and
 * puts the preset in the hyperparameter box to edit. */
function showPreset() {
  showEnvParams();
  const algo = algorithms.get($("algo").value);
  if (!algo) return;
  $("defaults").textContent = JSON.stringify(fromStruct(algo.defaults), null, 1);
  const preset = algo.presets.find((p) => p.envId === $("env").value);
  const values = preset ? fromStruct(preset.hyperparams) : {};
  $("preset").textContent = preset
    ? `Preset of ${algo.name} for ${preset.envId}: ${JSON.stringify(values)}`
    : `${algo.name} has no preset for ${$("env").value}: its defaults apply.`;
  $("hyperparams").value = JSON.stringify(values, null, 1);
}

/** Lists the chosen environment's parameters with what each allows and its default. */
function showEnvParams() {
  const env = environments.get($("env").value);
  const help = $("env-params-help");
  help.replaceChildren();
  for (const p of env?.parameters || []) {
    const kind = p[p.kind] || {};
    const fallback = kind.default ?? "";
    help.append(el("li", `${p.name}: ${p.doc}; ${p.allowed} (default ${fallback})`));
  }
  if (!help.children.length) help.append(el("li", "This environment has no parameters."));
}

/** Parses a JSON object from a form field, naming the field when it is not one. */
function jsonObject(field, what) {
  const value = JSON.parse($(field).value || "{}");
  if (typeof value !== "object" || value === null || Array.isArray(value)) {
    throw new Error(`the ${what} must be a JSON object`);
  }
  return value;
}

/** Parses "a=1, b=2" into labels. */
function parseLabels(text) {
  const labels = {};
  for (const part of text.split(",").map((s) => s.trim()).filter(Boolean)) {
    const eq = part.indexOf("=");
    if (eq <= 0) throw new Error(`label "${part}" is not key=value`);
    labels[part.slice(0, eq).trim()] = part.slice(eq + 1).trim();
  }
  return labels;
}

/** Sends the form as a StartJob; the server validates it and says what is wrong. */
async function startJob(event) {
  event.preventDefault();
  let spec;
  try {
    const hyperparams = jsonObject("hyperparams", "hyperparameters");
    const envParams = jsonObject("env-params", "environment parameters");
    spec = {
      name: $("name").value.trim(),
      envId: $("env").value,
      algo: $("algo").value,
      totalSteps: Number($("total-steps").value),
      seed: Number($("seed").value),
      hyperparams: toValueMap(hyperparams),
      envParams: toValueMap(envParams),
      evalEverySteps: Number($("eval-every").value),
      evalEpisodes: Number($("eval-episodes").value),
      labels: parseLabels($("labels").value),
    };
  } catch (e) {
    showError(`Cannot start the job: ${e.message}`);
    return;
  }
  $("start").disabled = true;
  try {
    const job = await unary("StartJob", { spec });
    showError(null);
    showNotice(`Started ${job.jobId} (${job.state.replace("JOB_STATE_", "")})`);
  } catch (e) {
    showError(`Cannot start the job: ${e.message}`);
  } finally {
    $("start").disabled = false;
  }
  await refreshJobs();
}

async function main() {
  // The API's proto, parsed as it is on disk; its two imports are protobuf.js's built-ins.
  const text = await (await fetch("dojo/v1/dojo.proto")).text();
  const parsed = protobuf.parse(text);
  root = parsed.root;
  for (const file of parsed.imports) root.addJSON(protobuf.common[file].nested);
  root.resolveAll();

  $("token").value = token;
  $("token-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    token = $("token").value.trim();
    sessionStorage.setItem("dojo-token", token);
    showNotice(token ? "Token set." : "Token cleared.");
    await Promise.all([refreshJobs(), loadChoices()]);
  });
  $("env").addEventListener("change", showPreset);
  $("algo").addEventListener("change", showPreset);
  $("start-form").addEventListener("submit", startJob);
  draw();
  await Promise.all([refreshJobs(), loadChoices()]);
  document.body.dataset.ready = "1";
  setInterval(refreshJobs, REFRESH_MS);
}

main().catch((e) => showError(`The dashboard failed to start: ${e.message}`));
