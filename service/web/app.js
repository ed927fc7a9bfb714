// TraceForge web page: sign in with an API token, upload videos, follow jobs, look at chunks, download archives.
// Plain JavaScript, no build step, nothing loaded from elsewhere. The token lives in sessionStorage (this
// tab only) and goes in the Authorization header of every /v1 call; images and the archive need that
// header too, so they are fetched and shown or saved through blob: URLs.
"use strict";

const TOKEN_KEY = "traceforge.token";
const TERMINAL = ["succeeded", "failed", "canceled"];
const LIST_EVERY_MS = 2000;
const JOB_EVERY_MS = 1000;
const MAX_CHUNKS_SHOWN = 50;
const MIME = { gif: "image/gif", png: "image/png", jpg: "image/jpeg", mp4: "video/mp4" };

const $ = (id) => document.getElementById(id);
let token = sessionStorage.getItem(TOKEN_KEY);
let timer = null;          // the one polling timer of the visible view
let viewSeq = 0;           // bumps on every route change; stale async work checks it and stops
let blobUrls = [];         // object URLs of the job view, revoked when it is left

class ApiError extends Error {
  constructor(status, message) { super(message); this.status = status; }
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("data-")) e.setAttribute(k, v);
    else e[k] = v;
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

async function errorText(r) {
  try {
    const body = await r.json();
    return typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
  } catch (_) {
    return `${r.status} ${r.statusText}`;
  }
}

// fetch with the bearer token; throws ApiError on a non-2xx answer (and signs out on 401).
async function api(path, opts = {}) {
  const headers = Object.assign({}, opts.headers || {}, { Authorization: "Bearer " + token });
  const r = await fetch(path, Object.assign({}, opts, { headers }));
  if (r.status === 401) {
    const msg = await errorText(r);
    signOut("Signed out: " + msg);
    throw new ApiError(401, msg);
  }
  if (!r.ok) throw new ApiError(r.status, await errorText(r));
  return r;
}

function pct(p) { return `${Math.round((p || 0) * 100)}%`; }
function when(iso) { return iso ? new Date(iso).toLocaleString() : ""; }
function kb(n) { return n >= 1 << 20 ? `${(n / (1 << 20)).toFixed(1)} MB` : `${Math.max(1, Math.round(n / 1024))} KB`; }

function stopTimer() { if (timer) { clearTimeout(timer); timer = null; } }

function show(view) {
  for (const id of ["signin-view", "jobs-view", "job-view"]) $(id).hidden = id !== view;
  $("signout").hidden = view === "signin-view";
}

// ---- sign in / out -------------------------------------------------------------------------------

function signOut(message = "") {
  token = null;
  sessionStorage.removeItem(TOKEN_KEY);
  $("signin-error").textContent = message;
  if (location.hash && location.hash !== "#/") location.hash = "#/";
  route();
}

$("signin-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const t = $("token").value.trim();
  if (!t) return;
  $("signin-error").textContent = "";
  try {
    const r = await fetch("/v1/jobs?page_size=1", { headers: { Authorization: "Bearer " + t } });
    if (!r.ok) { $("signin-error").textContent = `Token refused: ${await errorText(r)}`; return; }
  } catch (e) {
    $("signin-error").textContent = `Cannot reach the service: ${e.message}`;
    return;
  }
  token = t;
  sessionStorage.setItem(TOKEN_KEY, t);
  $("token").value = "";
  route();
});

$("signout").addEventListener("click", () => signOut());

// ---- upload --------------------------------------------------------------------------------------

$("upload-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const file = $("file").files[0];
  if (!file) return;
  const form = new FormData();
  form.append("file", file, file.name);
  const instruction = $("instruction").value.trim();
  if (instruction) form.append("options", JSON.stringify({ instruction }));

  const xhr = new XMLHttpRequest();
  const bar = $("upload-progress"), text = $("upload-text");
  $("upload-status").hidden = false;
  $("upload-btn").disabled = true;
  bar.value = 0;
  text.className = "";
  text.textContent = `Uploading ${file.name}…`;
  xhr.upload.onprogress = (e) => {
    if (!e.lengthComputable) return;
    bar.value = e.loaded / e.total;
    text.textContent = `Uploading ${file.name}: ${kb(e.loaded)} of ${kb(e.total)} (${pct(e.loaded / e.total)})`;
  };
  xhr.onload = () => {
    $("upload-btn").disabled = false;
    let body = null;
    try { body = JSON.parse(xhr.responseText); } catch (_) { /* not JSON */ }
    if (xhr.status === 202 && body) {
      bar.value = 1;
      text.textContent = `Uploaded ${file.name}: job ${body.id} is ${body.status}.`;
      $("upload-form").reset();
      refreshJobs();
    } else {
      if (xhr.status === 401) { signOut("Signed out: the token was refused."); return; }
      const detail = body && body.detail ? (typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail))
        : `${xhr.status} ${xhr.statusText}`;
      text.className = "error";
      text.textContent = `Upload failed (${xhr.status}): ${detail}`;
    }
  };
  xhr.onerror = () => {
    $("upload-btn").disabled = false;
    text.className = "error";
    text.textContent = "Upload failed: the connection was lost.";
  };
  xhr.open("POST", "/v1/jobs");
  xhr.setRequestHeader("Authorization", "Bearer " + token);
  xhr.send(form);
});

// ---- job list ------------------------------------------------------------------------------------

function progressCell(job) {
  const p = el("progress", { max: 1, value: job.status === "succeeded" ? 1 : (job.progress || 0) });
  return el("td", {}, p, " ", pct(job.status === "succeeded" ? 1 : job.progress));
}

async function refreshJobs() {
  const seq = viewSeq;
  stopTimer();
  try {
    const r = await api("/v1/jobs?page_size=50");
    const { jobs } = await r.json();
    if (seq !== viewSeq) return;
    const tbody = $("jobs").querySelector("tbody");
    tbody.replaceChildren(...jobs.map((j) => {
      const tr = el("tr", { "data-job-id": j.id, "data-status": j.status, title: j.error || "" },
        el("td", {}, el("a", { href: `#/jobs/${j.id}` }, j.input.name)),
        el("td", { class: `status-${j.status}` }, j.status),
        el("td", {}, j.stage || ""),
        progressCell(j),
        el("td", {}, `${j.chunks} (${j.chunks_3d}/${j.chunks_2d})`),
        el("td", {}, `${j.triplets} (${j.triplets_3d}/${j.triplets_2d})`),
        el("td", {}, when(j.created_at)));
      tr.addEventListener("click", () => { location.hash = `#/jobs/${j.id}`; });
      return tr;
    }));
    $("jobs-empty").hidden = jobs.length > 0;
    $("jobs-error").textContent = "";
    $("jobs-updated").textContent = `updated ${new Date().toLocaleTimeString()}`;
  } catch (e) {
    if (e.status === 401) return;
    $("jobs-error").textContent = `Could not list jobs: ${e.message}`;
  }
  if (seq === viewSeq) timer = setTimeout(refreshJobs, LIST_EVERY_MS);
}

// ---- one job -------------------------------------------------------------------------------------

// Fetch an authenticated file into an <img>; resolves true once the image decoded.
async function loadImage(img, url, ext) {
  const r = await api(url);
  const blob = new Blob([await r.arrayBuffer()], { type: MIME[ext] || "application/octet-stream" });
  const src = URL.createObjectURL(blob);
  blobUrls.push(src);
  await new Promise((resolve, reject) => {
    img.onload = resolve;
    img.onerror = () => reject(new Error("the image could not be decoded"));
    img.src = src;
  });
  img.dataset.loaded = "1";
  return true;
}

// The first of ``files`` that the chunk has, shown in a figure; a 404 moves on to the next one.
async function chunkPicture(jobId, k, files, caption) {
  const img = el("img", { alt: `chunk ${k} ${caption}`, class: "preview" });
  const cap = el("figcaption", {}, caption);
  const fig = el("figure", {}, img, cap);
  (async () => {
    for (const f of files) {
      try {
        await loadImage(img, `/v1/jobs/${jobId}/chunks/${k}/${f}`, f.split(".").pop());
        img.dataset.file = f;
        cap.textContent = `${caption} (${f})`;
        return;
      } catch (e) {
        if (e.status !== 404) { cap.textContent = `${caption}: ${e.message}`; return; }
      }
    }
    cap.textContent = `${caption}: not available`;
    img.remove();
  })();
  return fig;
}

let chunkKeys = null;  // the shown job's triplet keys per chunk (manifest)

async function renderChunk(jobId, k, seq) {
  const box = el("section", { class: "chunk", "data-chunk": k }, el("h3", {}, `Chunk ${k}`));
  $("chunks").append(box);
  const pics = el("div", { class: "pics" });
  box.append(pics);
  pics.append(await chunkPicture(jobId, k, ["preview.gif", "rgb.jpg"], "tracks"));
  pics.append(await chunkPicture(jobId, k, ["trace3d.png"], "trace"));
  try {
    const meta = await (await api(`/v1/jobs/${jobId}/chunks/${k}/json`)).json();
    if (seq !== viewSeq) return;
    // The chunk route serves the chunk's first triplet (reference frame = the chunk's start).
    const [a, b] = meta.chunk_frames || meta.frames || [];
    const keys = (chunkKeys && chunkKeys[k]) || [];
    const facts = `${meta.mode === "3d" ? "3D" : "2D"}${meta.scale ? ", " + meta.scale + " scale" : ""}` +
      `, frames ${a}–${b}, ${keys.length} triplet${keys.length === 1 ? "" : "s"}` +
      (keys.length ? ` (reference frames ${keys.map((x) => Number(x.split("-").pop())).join(", ")})` : "") +
      `, tracker ${meta.tracker || "?"}, pose ${(meta.pose && meta.pose.source) || "none"}`;
    box.insertBefore(el("p", { class: "muted" }, facts + (meta.reason ? ` (${meta.reason})` : "")), pics);
    const instr = meta.instructions || [];
    const list = el("ul", { class: "instructions" });
    for (const i of instr) list.append(el("li", {}, el("b", {}, `${i.style}: `), i.text));
    if (!instr.length) list.append(el("li", { class: "muted" }, meta.instructions_note || "none"));
    if (meta.instructions_error) list.append(el("li", { class: "error" }, `model error: ${meta.instructions_error}`));
    box.append(el("div", {}, el("strong", {}, "Instructions"), list));
  } catch (e) {
    if (e.status !== 401) box.append(el("p", { class: "error" }, `chunk metadata: ${e.message}`));
  }
}

function renderFacts(job) {
  const rows = [
    ["status", el("span", { class: `status-${job.status}`, id: "job-status", "data-status": job.status }, job.status)],
    ["stage", job.stage || ""],
    ["progress", el("span", {}, el("progress", { max: 1, value: job.status === "succeeded" ? 1 : job.progress }), " ",
      pct(job.status === "succeeded" ? 1 : job.progress))],
    ["chunks", `${job.chunks} (${job.chunks_3d} 3D, ${job.chunks_2d} 2D)`],
    ["triplets", `${job.triplets} (${job.triplets_3d} 3D, ${job.triplets_2d} 2D)`],
    ["attempts", `${job.attempts} of ${job.max_attempts}`],
    ["input", `${job.input.name} (${kb(job.input.bytes)})`],
    ["created", when(job.created_at)],
    ["finished", when(job.finished_at)],
    ["job id", job.id],
  ];
  $("job-facts").replaceChildren(...rows.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
  $("job-error").textContent = job.error ? `Error: ${job.error}` : "";
}

async function showJob(jobId) {
  const seq = viewSeq;
  let chunksShown = false;
  $("job-title").textContent = "Job";
  $("job-facts").replaceChildren();
  $("chunks").replaceChildren();
  $("download").hidden = true;
  $("download-text").textContent = "";
  const poll = async () => {
    if (seq !== viewSeq) return;
    let job;
    try {
      job = await (await api(`/v1/jobs/${jobId}`)).json();
    } catch (e) {
      if (e.status !== 401 && seq === viewSeq) {
        $("job-error").textContent = e.status === 404 ? "No such job." : `Could not load the job: ${e.message}`;
      }
      return;
    }
    if (seq !== viewSeq) return;
    $("job-title").textContent = `${job.input.name} (${job.video_id})`;
    renderFacts(job);
    if (job.status === "succeeded" && !chunksShown) {
      chunksShown = true;
      const download = $("download");
      download.hidden = false;
      download.onclick = () => downloadArchive(job);
      const n = Math.min(job.chunks, MAX_CHUNKS_SHOWN);
      try {  // each chunk's triplet keys, from the manifest
        const man = await (await api(`/v1/jobs/${job.id}/manifest`)).json();
        chunkKeys = (man.chunks || []).map((c) => c.triplets || []);
      } catch (e) {
        chunkKeys = null;
      }
      if (job.chunks === 0) $("chunks").append(el("p", { class: "muted" }, "This job produced no chunks."));
      if (job.chunks > n) $("chunks").append(el("p", { class: "muted" }, `Showing the first ${n} of ${job.chunks} chunks.`));
      for (let k = 0; k < n && seq === viewSeq; k++) await renderChunk(job.id, k, seq);
    }
    if (!TERMINAL.includes(job.status) && seq === viewSeq) timer = setTimeout(poll, JOB_EVERY_MS);
  };
  await poll();
}

async function downloadArchive(job) {
  const text = $("download-text");
  $("download").disabled = true;
  text.textContent = "Downloading…";
  try {
    const blob = await (await api(`/v1/jobs/${job.id}/archive`)).blob();
    const url = URL.createObjectURL(blob);
    const a = el("a", { href: url, download: `${job.video_id}.tar` });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60000);
    text.textContent = `Saved ${job.video_id}.tar (${kb(blob.size)}).`;
  } catch (e) {
    text.textContent = `Download failed: ${e.message}`;
  } finally {
    $("download").disabled = false;
  }
}

// ---- routing -------------------------------------------------------------------------------------

function route() {
  viewSeq += 1;
  stopTimer();
  for (const u of blobUrls) URL.revokeObjectURL(u);
  blobUrls = [];
  if (!token) { show("signin-view"); $("who").textContent = ""; return; }
  $("who").textContent = "signed in";
  const m = location.hash.match(/^#\/jobs\/([A-Za-z0-9_-]+)$/);
  if (m) { show("job-view"); showJob(m[1]); } else { show("jobs-view"); refreshJobs(); }
}

window.addEventListener("hashchange", route);
route();
