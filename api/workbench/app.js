// panoplan workbench: the jobs of one API key, a job's floorplan and its alignments to review.
// Plain browser JavaScript against the service's own /v1 API; nothing to build.
"use strict";

const ACTIVE = new Set(["uploading", "queued", "running"]);
const PAGE = 50;
const state = { key: localStorage.getItem("panoplan.key") || "", job: null, items: [], index: -1,
  cursor: null, jobsCursor: null, timer: null, blobs: new Map() };

const $ = (id) => document.getElementById(id);

function say(text, error = false) {
  const box = $("message");
  box.hidden = !text;
  box.textContent = text || "";
  box.className = error ? "error" : "";
}

async function api(path, options = {}) {
  const headers = Object.assign({}, options.headers || {});
  if (state.key) headers.Authorization = `Bearer ${state.key}`;
  if (options.json !== undefined) {
    headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(options.json);
  }
  const answer = await fetch(path, Object.assign({}, options, { headers }));
  if (!answer.ok) {
    let detail = `${answer.status}`;
    try {
      const body = await answer.json();
      if (body.error) detail = `${body.error.code}: ${body.error.message}`;
    } catch (ignored) { /* not JSON */ }
    throw new Error(detail);
  }
  return answer;
}

// An image behind the API key: fetched with the header, shown from a blob URL (kept per path).
async function authImage(img, path) {
  img.dataset.path = path;
  if (!state.blobs.has(path)) {
    const blob = await (await api(path)).blob();
    state.blobs.set(path, URL.createObjectURL(blob));
  }
  if (img.dataset.path === path) img.src = state.blobs.get(path);
}

// ------------------------------------------------------------------ jobs

async function showJobs(more = false) {
  stopPolling();
  $("job-view").hidden = true;
  $("jobs-view").hidden = false;
  $("where").textContent = "Jobs";
  const body = $("jobs").querySelector("tbody");
  if (!more) { body.textContent = ""; state.jobsCursor = null; }
  const query = new URLSearchParams({ limit: String(PAGE) });
  if (more && state.jobsCursor) query.set("cursor", state.jobsCursor);
  const page = await (await api(`/v1/jobs?${query}`)).json();
  state.jobsCursor = page.next_cursor;
  $("more-jobs").hidden = !page.next_cursor;
  for (const job of page.jobs) {
    const row = document.createElement("tr");
    row.dataset.job = job.id;
    row.innerHTML = `<td><code></code></td><td><span class="state"></span></td>
      <td><progress max="1"></progress> <span class="pct"></span></td><td class="quality"></td><td class="created"></td>`;
    fillJobRow(row, job);
    row.addEventListener("click", () => { location.hash = `#/jobs/${job.id}`; });
    body.appendChild(row);
  }
  if (!page.jobs.length && !more) say("No jobs for this key yet.");
  if (page.jobs.some((job) => ACTIVE.has(job.state))) {
    state.timer = setTimeout(() => refreshJobRows(), 2000);
  }
}

function fillJobRow(row, job) {
  row.querySelector("code").textContent = job.id;
  const badge = row.querySelector(".state");
  badge.textContent = job.stage && job.state === "running" ? `${job.state} · ${job.stage}` : job.state;
  badge.className = `state ${job.state}`;
  row.querySelector("progress").value = job.progress || 0;
  row.querySelector(".pct").textContent = `${Math.round(100 * (job.progress || 0))} %`;
  row.querySelector(".quality").textContent = job.quality ? job.quality.verdict : "";
  row.querySelector(".created").textContent = (job.created_at || "").replace("T", " ").slice(0, 19);
}

async function refreshJobRows() {
  let active = false;
  for (const row of $("jobs").querySelectorAll("tbody tr")) {
    const badge = row.querySelector(".state");
    if (!ACTIVE.has(badge.className.replace("state ", ""))) continue;
    const job = await (await api(`/v1/jobs/${row.dataset.job}`)).json();
    fillJobRow(row, job);
    active = active || ACTIVE.has(job.state);
  }
  if (active && !$("jobs-view").hidden) state.timer = setTimeout(refreshJobRows, 2000);
}

function stopPolling() {
  if (state.timer) clearTimeout(state.timer);
  state.timer = null;
}

// ------------------------------------------------------------------ one job

async function showJob(id) {
  stopPolling();
  $("jobs-view").hidden = true;
  $("job-view").hidden = false;
  $("where").textContent = `Job ${id}`;
  $("job-title").textContent = `Job ${id}`;
  const job = await (await api(`/v1/jobs/${id}`)).json();
  state.job = job;
  showJobHead(job);
  if (job.state === "succeeded") {
    await Promise.all([loadPlan(job), loadAlignments(job)]);
  } else {
    $("plan").textContent = job.error ? `${job.error.code}: ${job.error.message}` : "The floorplan appears when the job has succeeded.";
    pollJob(job.id, job.generation);
  }
}

function showJobHead(job) {
  const badge = $("job-state");
  badge.textContent = job.stage && job.state === "running" ? `${job.state} · ${job.stage}` : job.state;
  badge.className = `state ${job.state}`;
  $("job-progress").value = job.progress || 0;
  $("job-quality").textContent = job.quality ? `quality: ${job.quality.verdict}` : "";
  $("resolve").disabled = job.state !== "succeeded";
  for (const kind of ["svg", "pdf", "dxf"]) {
    const link = $(`download-${kind}`);
    link.hidden = job.state !== "succeeded";
    link.onclick = (event) => { event.preventDefault(); download(`/v1/jobs/${job.id}/floorplan.${kind}`, `${job.id}.${kind}`); };
  }
}

async function download(path, name) {
  const blob = await (await api(path)).blob();
  const link = document.createElement("a");
  link.href = URL.createObjectURL(blob);
  link.download = name;
  link.click();
  setTimeout(() => URL.revokeObjectURL(link.href), 1000);
}

function pollJob(id, generation) {
  state.timer = setTimeout(async () => {
    try {
      const job = await (await api(`/v1/jobs/${id}`)).json();
      if (!state.job || state.job.id !== id) return;
      state.job = job;
      showJobHead(job);
      if (job.state === "succeeded") {
        say(generation !== undefined && job.generation !== generation ? "Re-solved: the new floorplan is shown." : "");
        await Promise.all([loadPlan(job), loadAlignments(job)]);
      } else if (ACTIVE.has(job.state)) {
        pollJob(id, generation);
      } else if (job.error) {
        say(`${job.error.code}: ${job.error.message}`, true);
      }
    } catch (error) { say(error.message, true); }
  }, 1000);
}

// The floorplan SVG inline, zoomed and panned through its viewBox.
async function loadPlan(job) {
  const text = await (await api(`/v1/jobs/${job.id}/floorplan.svg?generation=${job.generation}`)).text();
  const plan = $("plan");
  plan.innerHTML = text;
  const svg = plan.querySelector("svg");
  svg.removeAttribute("width");
  svg.removeAttribute("height");
  svg.dataset.generation = String(job.generation);
  const full = svg.getAttribute("viewBox").split(" ").map(Number);
  let box = full.slice();
  const apply = () => svg.setAttribute("viewBox", box.join(" "));
  svg.addEventListener("wheel", (event) => {
    event.preventDefault();
    const rect = svg.getBoundingClientRect();
    const fx = (event.clientX - rect.left) / rect.width, fy = (event.clientY - rect.top) / rect.height;
    const zoom = event.deltaY > 0 ? 1.15 : 1 / 1.15;
    const w = box[2] * zoom, h = box[3] * zoom;
    box = [box[0] + (box[2] - w) * fx, box[1] + (box[3] - h) * fy, w, h];
    apply();
  }, { passive: false });
  let drag = null;
  svg.addEventListener("pointerdown", (event) => { drag = [event.clientX, event.clientY, box[0], box[1]]; svg.setPointerCapture(event.pointerId); });
  svg.addEventListener("pointermove", (event) => {
    if (!drag) return;
    const rect = svg.getBoundingClientRect();
    const scale = Math.max(box[2] / rect.width, box[3] / rect.height);
    box = [drag[2] - (event.clientX - drag[0]) * scale, drag[3] - (event.clientY - drag[1]) * scale, box[2], box[3]];
    apply();
  });
  svg.addEventListener("pointerup", () => { drag = null; });
  svg.addEventListener("dblclick", () => { box = full.slice(); apply(); });
}

// ------------------------------------------------------------------ alignments

async function loadAlignments(job, more = false) {
  if (!more) { state.items = []; state.cursor = null; state.index = -1; $("alignments").textContent = ""; }
  const query = new URLSearchParams({ order: "review", limit: String(PAGE) });
  if (more && state.cursor) query.set("cursor", state.cursor);
  const page = await (await api(`/v1/jobs/${job.id}/alignments?${query}`)).json();
  state.cursor = page.next_cursor;
  $("more-alignments").hidden = !page.next_cursor;
  $("align-count").textContent = `(${page.total})`;
  const list = $("alignments");
  for (const item of page.items) {
    const row = document.createElement("li");
    row.dataset.index = String(state.items.length);
    row.dataset.id = item.id;
    state.items.push(item);
    row.innerHTML = `<span class="pair-names"></span><span class="score"></span><span class="decision"></span>`;
    fillAlignmentRow(row, item);
    row.addEventListener("click", () => select(Number(row.dataset.index)));
    list.appendChild(row);
  }
  if (!more && state.items.length) select(0);
}

function fillAlignmentRow(row, item) {
  row.querySelector(".pair-names").innerHTML = "";
  row.querySelector(".pair-names").append(`${item.pano_a} ↔ ${item.pano_b} · ${item.wdo_type} `);
  if (item.accepted) {
    const used = document.createElement("span");
    used.className = "used";
    used.textContent = "used";
    row.querySelector(".pair-names").append(used);
  }
  row.querySelector(".score").textContent = item.score.toFixed(3);
  const decision = row.querySelector(".decision");
  decision.textContent = item.decision || "";
  decision.className = `decision ${item.decision ? `decision-${item.decision}` : ""}`;
}

function select(index) {
  if (index < 0 || index >= state.items.length) return;
  state.index = index;
  const item = state.items[index];
  for (const row of $("alignments").children) row.classList.toggle("selected", Number(row.dataset.index) === index);
  const row = $("alignments").children[index];
  if (row) row.scrollIntoView({ block: "nearest" });
  $("current").hidden = false;
  $("current").dataset.id = item.id;
  $("name-a").textContent = item.pano_a;
  $("name-b").textContent = item.pano_b;
  const base = `/v1/jobs/${state.job.id}`;
  authImage($("thumb-a"), `${base}/thumbnails/${encodeURIComponent(item.pano_a)}.jpg`).catch(() => {});
  authImage($("thumb-b"), `${base}/thumbnails/${encodeURIComponent(item.pano_b)}.jpg`).catch(() => {});
  authImage($("preview"), `${base}/alignments/${item.id}/preview.png?generation=${state.job.generation}`).catch((error) => say(error.message, true));
  const pose = item.relative_pose;
  $("facts").innerHTML = "";
  $("facts").append(`${item.wdo_type} · score ${item.score.toFixed(3)} · ${item.accepted ? "used by the floor" : "not used"} · ` +
    `moves ${item.impact ?? 0} pano(s) if decided against the floor · pose x ${pose.x.toFixed(2)} m, y ${pose.y.toFixed(2)} m, ` +
    `yaw ${pose.yaw_deg.toFixed(1)}° · decision: ${item.decision || "none"}`);
}

// Decisions go out one after another, in the order given; the selection moves on at once,
// so a reviewer can keep pressing keys while the answers come back.
let pending = Promise.resolve();

function decide(decision) {
  const index = state.index;
  const item = state.items[index];
  if (!item || !state.job) return pending;
  const jobId = state.job.id;
  if (decision) select(Math.min(index + 1, state.items.length - 1));
  pending = pending.then(async () => {
    const answer = await api(`/v1/jobs/${jobId}/alignments/${item.id}`, { method: "PATCH", json: { decision } });
    Object.assign(item, await answer.json());
    const row = $("alignments").children[index];
    if (row) fillAlignmentRow(row, item);
    if (state.index === index) select(index);
  });
  pending = pending.catch((error) => say(error.message, true));
  return pending;
}

async function resolve() {
  await pending;  // every decision recorded first
  const job = state.job;
  if (!job || job.state !== "succeeded") return;
  const answer = await (await api(`/v1/jobs/${job.id}/restart`, { method: "POST", json: { apply_decisions: true } })).json();
  say("Re-solving with your decisions…");
  state.job = answer;
  showJobHead(answer);
  pollJob(job.id, job.generation);
}

// ------------------------------------------------------------------ wiring

function route() {
  say("");
  const match = location.hash.match(/^#\/jobs\/([^/]+)$/);
  const shown = match ? showJob(decodeURIComponent(match[1])) : showJobs();
  shown.catch((error) => {
    const needsKey = error.message.startsWith("unauthorized") || error.message.startsWith("401");
    say(needsKey ? `Enter a valid API key (${error.message})` : error.message, true);
  });
}

function onKey(event) {
  if ($("job-view").hidden || event.target.tagName === "INPUT" || event.metaKey || event.ctrlKey) return;
  const actions = {
    j: () => select(state.index + 1), ArrowDown: () => select(state.index + 1),
    k: () => select(state.index - 1), ArrowUp: () => select(state.index - 1),
    a: () => decide("accept"), x: () => decide("reject"), u: () => decide(null), R: () => resolve(),
  };
  const action = actions[event.key];
  if (!action) return;
  event.preventDefault();
  Promise.resolve(action()).catch((error) => say(error.message, true));
}

$("key").value = state.key;
$("key-form").addEventListener("submit", (event) => {
  event.preventDefault();
  state.key = $("key").value.trim();
  localStorage.setItem("panoplan.key", state.key);
  route();
});
$("accept").addEventListener("click", () => decide("accept"));
$("reject").addEventListener("click", () => decide("reject"));
$("undo").addEventListener("click", () => decide(null));
$("resolve").addEventListener("click", () => resolve().catch((e) => say(e.message, true)));
$("more-jobs").addEventListener("click", () => showJobs(true).catch((e) => say(e.message, true)));
$("more-alignments").addEventListener("click", () => loadAlignments(state.job, true).catch((e) => say(e.message, true)));
document.addEventListener("keydown", onKey);
window.addEventListener("hashchange", route);
route();
