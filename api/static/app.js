/* mocap-pf dashboard: jobs, a job's scene / errors / chronogram / ESS, batches and studies.
   Plain JavaScript over the REST API; uPlot (vendored) draws the series. Long series are
   thinned for drawing only (MAX_POINTS); the CSV downloads stay full. */
"use strict";

const MAX_POINTS = 2000;
const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
  "#7f7f7f", "#bcbd22", "#17becf"];

const DEFAULT_PRESET = "seed-cube";  // the thesis' scene

let timers = [];
const view = document.getElementById("view");
const colour = (m) => COLOURS[m % COLOURS.length];

function later(fn, ms) { const t = setTimeout(fn, ms); timers.push(t); return t; }
function clearTimers() { timers.forEach(clearTimeout); timers = []; }
/* Each view polls while it is shown. route() starts a new view: a poll whose answer comes
   after that (its fetch was in flight) must neither draw nor re-arm its timer. */
let viewNumber = 0;
function currentView() { const shown = viewNumber; return () => shown === viewNumber; }

/* ---------------- token ----------------
   With MOCAP_READ_TOKEN / MOCAP_API_TOKEN set, every call needs `Authorization: Bearer`. The
   token typed in the header is kept in this browser's localStorage and sent on every call
   (downloads included); a 401 shows a message asking for it. */
const TOKEN_KEY = "mocap-pf.token";
const authMessage = document.getElementById("auth-message");
let authFailed = null;  // "read" or "write": what the last 401 refused

function token() { return localStorage.getItem(TOKEN_KEY) || ""; }

function authHeaders() {
  const t = token();
  return t ? { Authorization: `Bearer ${t}` } : {};
}

function askForToken(detail, kind) {
  authFailed = kind;
  const refused = token() ? "The token given was refused: " : "";
  const text = `${refused}${detail}. Enter the token in the Token field above.`;
  authMessage.textContent = text.charAt(0).toUpperCase() + text.slice(1);
  authMessage.hidden = false;
}

function authWorked(kind) {
  if (authFailed && (kind === "write" || authFailed === kind)) {
    authFailed = null; authMessage.hidden = true;
  }
}

async function authFetch(path, options = {}) {
  const kind = (options.method || "GET") === "GET" ? "read" : "write";
  const response = await fetch(path, {
    ...options, headers: { ...(options.headers || {}), ...authHeaders() },
  });
  if (response.status === 401) {
    let detail = "This server needs a bearer token";
    try { detail = (await response.clone().json()).detail || detail; } catch (error) { /* not JSON */ }
    askForToken(detail, kind);
  } else if (response.ok) authWorked(kind);
  return response;
}

async function api(path, options = {}) {
  const response = await authFetch(path, {
    ...options, headers: { "Content-Type": "application/json", Accept: "application/json" },
  });
  const text = await response.text();
  const body = text ? JSON.parse(text) : null;
  if (!response.ok) {
    const detail = body && (body.detail || body.title) ? (body.detail || body.title) : response.status;
    throw Object.assign(new Error(String(detail)), { status: response.status });
  }
  return body;
}

/* A link whose target is fetched with the token, then saved (download) or shown (new tab). */
function authLink(a, filename) {
  a.addEventListener("click", async (event) => {
    event.preventDefault();
    const response = await authFetch(a.href);
    if (!response.ok) return;
    const url = URL.createObjectURL(await response.blob());
    const save = document.createElement("a");
    save.href = url;
    if (filename) save.download = filename; else save.target = "_blank";
    document.body.append(save); save.click(); save.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  });
  return a;
}

function setupToken() {
  const form = document.getElementById("token-form");
  const input = form.querySelector("[name=token]");
  input.value = token();
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    const value = input.value.trim();
    if (value) localStorage.setItem(TOKEN_KEY, value); else localStorage.removeItem(TOKEN_KEY);
    authFailed = null; authMessage.hidden = true;
    route();
  });
}

function mount(id) {
  view.replaceChildren(document.getElementById(id).content.cloneNode(true));
  return view;
}

function cell(row, text) { const td = row.insertCell(); td.textContent = text; return td; }
function fmt(value, digits = 1) {
  return value === null || value === undefined ? "–" : Number(value).toFixed(digits);
}
function pct(value) {
  return value === null || value === undefined ? "–" : `${(100 * value).toFixed(1)} %`;
}

/* Angles as the engine CLI writes them: a number of radians, or [k][*]pi[/N]. */
const PI_FRACTION = /^\s*(?:(\d*\.?\d+)\s*\*?\s*)?pi\s*(?:\/\s*(\d*\.?\d+))?\s*$/i;

function parseAngle(text, field) {
  const match = String(text).match(PI_FRACTION);
  let value;
  if (match) {
    const k = match[1] === undefined ? 1 : Number(match[1]);
    const n = match[2] === undefined ? 1 : Number(match[2]);
    value = n > 0 ? (k * Math.PI) / n : NaN;
  } else if (/^\s*[+-]?(\d+\.?\d*|\.\d+)(e[+-]?\d+)?\s*$/i.test(text)) value = Number(text);
  if (value === undefined || !Number.isFinite(value) || value <= 0) {
    throw new Error(`${field}: expected a positive angle in radians, a number or an ` +
      `expression such as pi/180 or 2pi/540, got "${text}"`);
  }
  return value;
}

/* pi/180 for 0.01745..., else the number; the radians always follow: "pi/180 (0.0175 rad)". */
function piForm(rad) {
  const n = Math.PI / rad;
  for (const k of [1, 2, 3, 4, 5]) {
    const d = Math.round(k * n);
    if (d >= 1 && Math.abs(k * n - d) < 1e-9 * d) return `${k === 1 ? "" : k}pi${d === 1 ? "" : `/${d}`}`;
  }
  return null;
}
function angleText(rad) {
  if (rad === null || rad === undefined) return "–";
  const form = piForm(rad);
  const radians = `${Number(rad.toPrecision(3))} rad`;
  return form ? `${form} (${radians})` : `${radians} (${Number((rad * 180 / Math.PI).toPrecision(3))}°)`;
}

/* [3, 4, 5, 9] -> "3–5, 9" (at most `most` runs, then "…") */
function frameRuns(frames, most = 6) {
  const runs = [];
  for (const k of frames) {
    const last = runs[runs.length - 1];
    if (last && k === last[1] + 1) last[1] = k; else runs.push([k, k]);
  }
  const text = runs.slice(0, most).map(([a, b]) => (a === b ? `${a}` : `${a}–${b}`)).join(", ");
  return runs.length > most ? `${text}, …` : text;
}

/* ---------------- jobs list ---------------- */
function showJobs() {
  const root = mount("jobs-template");
  const form = root.querySelector("#job-filter");
  const tbody = root.querySelector("#jobs-table tbody");
  const more = root.querySelector("#more-jobs");
  let cursor = null;
  async function load(append) {
    const params = new URLSearchParams({ limit: "25" });
    const data = new FormData(form);
    if (data.get("status")) params.set("status", data.get("status"));
    if (data.get("batch")) params.set("batch", data.get("batch"));
    if (append && cursor) params.set("cursor", cursor);
    const page = await api(`/jobs?${params}`);
    if (!append) tbody.replaceChildren();
    for (const job of page.items) {
      const row = tbody.insertRow();
      row.dataset.jobId = job.id;
      const link = document.createElement("a");
      link.href = `#/jobs/${job.id}`; link.textContent = job.id;
      row.insertCell().append(link);
      cell(row, job.name || "");
      const status = cell(row, job.status); status.className = `status ${job.status}`;
      const bar = document.createElement("progress");
      bar.max = 1; bar.value = job.progress; row.insertCell().append(bar);
      cell(row, `${job.attempts}/${job.max_attempts}`);
      if (job.batch_id) {
        const b = document.createElement("a");
        b.href = `#/batches/${job.batch_id}`; b.textContent = job.batch_id;
        row.insertCell().append(b);
      } else cell(row, "");
      cell(row, new Date(job.created_at).toLocaleString());
    }
    cursor = page.next_cursor;
    more.hidden = !cursor;
  }
  form.addEventListener("change", () => load(false));
  more.addEventListener("click", () => load(true));
  const problem = root.querySelector(".error");
  const shown = currentView();
  const poll = () => load(false).then(() => { problem.textContent = ""; })
    .catch((error) => { problem.textContent = error.status === 401 ? "" : error.message; })
    .finally(() => { if (shown()) later(poll, 2000); });
  poll();
}

/* ---------------- submit ---------------- */
/* The filter fields each method takes, read from the service's own schema (/openapi.json: a
   job's filter is one schema per method, discriminated by "method"; engine.spec.METHOD_FIELDS):
   the form sends a method only the fields it takes (an EKF has no particle count). */
let methodSchemas = null;
async function methodFields(filter) {
  if (!methodSchemas) {
    try {
      const doc = await api("/openapi.json");
      const schemas = doc.components.schemas;
      const union = schemas.JobBody.properties.filter;
      methodSchemas = new Map(Object.entries(union.discriminator.mapping).map(([method, ref]) =>
        [method, new Set(Object.keys(schemas[ref.split("/").pop()].properties))]));
    } catch (error) { return filter; }  // no schema: the server names a field the method lacks
  }
  const taken = methodSchemas.get(filter.method || "bootstrap");
  if (!taken) return filter;  // an unknown method: the server names it
  return Object.fromEntries(Object.entries(filter).filter(([key]) => taken.has(key)));
}

async function showSubmit() {
  const root = mount("submit-template");
  const jobForm = root.querySelector("#job-form");
  const studyForm = root.querySelector("#study-form");
  // Until its handler is attached (after /presets), a click would submit the form as a page
  // load: the button stays disabled until then (a browser, like Playwright, waits for it).
  const submitButton = jobForm.querySelector("button[type=submit]");
  submitButton.disabled = true;
  const presets = await api("/presets");
  const select = jobForm.querySelector("[name=preset]");
  for (const preset of presets.presets) select.add(new Option(preset.name, preset.name));
  select.value = DEFAULT_PRESET;
  const noise = jobForm.querySelector("[name=noise_std_rad]");
  const noiseValue = jobForm.querySelector(".noise-value");
  const showNoise = () => {
    try { noiseValue.textContent = `= ${angleText(parseAngle(noise.value, "noise"))}`; }
    catch (error) { noiseValue.textContent = "not an angle"; }
  };
  select.addEventListener("change", () => {
    const chosen = presets.presets.find((p) => p.name === select.value);
    if (chosen) noise.value = piForm(chosen.scene.noise_std_rad) || String(chosen.scene.noise_std_rad);
    showNoise();
  });
  noise.addEventListener("input", showNoise);
  showNoise();
  jobForm.addEventListener("submit", async (event) => {
    event.preventDefault();
    const f = new FormData(jobForm);
    let noiseRad;
    try { noiseRad = parseAngle(f.get("noise_std_rad"), "scene.noise_std_rad"); } catch (error) {
      jobForm.querySelector(".error").textContent = error.message; return;
    }
    const body = {
      scene: { preset: f.get("preset"), noise_std_rad: noiseRad },
      filter: await methodFields({ method: f.get("method"), particles: Number(f.get("particles")),
        resampling: f.get("resampling") }),
      seed: Number(f.get("seed")),
    };
    if (f.get("name")) body.name = f.get("name");
    try {
      const accepted = await api("/jobs", { method: "POST", body: JSON.stringify(body) });
      location.hash = `#/jobs/${accepted.id}`;
    } catch (error) { jobForm.querySelector(".error").textContent = error.message; }
  });
  submitButton.disabled = false;
  studyFormFrom(studyForm, await api("/studies"));
}

/* The study form, built from GET /studies (engine.studies.STUDIES, the only definition of a
   study): one option per study; a field whose path the study sets itself (its sweep or fixed
   paths, e.g. the compare study's filter.method) is disabled while that study is chosen. The
   server turns the study into the batch (POST /studies/{name}/batches). */
function studyFormFrom(studyForm, listing) {
  const choice = studyForm.querySelector("[name=study]");
  const described = studyForm.querySelector(".study-description");
  const byName = new Map(listing.studies.map((s) => [s.name, s]));
  for (const study of listing.studies) {
    const tables = study.thesis_tables.length ? ` (thesis table ${study.thesis_tables.join(", ")})` : "";
    choice.add(new Option(`${study.name}${tables}`, study.name));
  }
  const covered = (sets, path) => sets.some((key) => path === key || path.startsWith(`${key}.`));
  const chosen = () => {
    const study = byName.get(choice.value);
    if (!study) return;
    described.textContent = `${study.description}; ${study.labels.length} points.`;
    for (const input of studyForm.querySelectorAll("[data-path]")) {
      input.disabled = covered(study.sets, input.dataset.path);
    }
    studyForm.querySelector("[name=repeats]").value = String(study.default_repeats);
  };
  choice.addEventListener("change", chosen);
  chosen();
  studyForm.addEventListener("submit", async (event) => {
    event.preventDefault();
    const f = new FormData(studyForm);  // disabled fields are left out: the study sets them
    let filter = {};
    if (f.has("method")) filter.method = f.get("method");
    if (f.has("particles")) filter.particles = Number(f.get("particles"));
    if (f.has("method")) filter = await methodFields(filter);
    const body = {
      name: `study ${f.get("study")}${f.has("method") ? ` (${f.get("method")})` : ""}`,
      base: { scene: { preset: DEFAULT_PRESET }, filter, seed: 0 },
      repeats: Number(f.get("repeats")),
    };
    try {
      const accepted = await api(`/studies/${encodeURIComponent(f.get("study"))}/batches`,
        { method: "POST", body: JSON.stringify(body) });
      location.hash = `#/batches/${accepted.id}`;
    } catch (error) { studyForm.querySelector(".error").textContent = error.message; }
  });
}

/* ---------------- one job ---------------- */
function showJob(id) {
  const root = mount("job-template");
  root.querySelector(".job-title").textContent = `Job ${id}`;
  const status = root.querySelector(".status");
  const bar = root.querySelector("progress");
  const detail = root.querySelector(".detail");
  const cancel = root.querySelector(".cancel");
  cancel.addEventListener("click", () => api(`/jobs/${id}/cancel`, { method: "POST" }));
  const shown = currentView();
  async function poll() {
    let job;
    try { job = await api(`/jobs/${id}`); } catch (error) {
      if (shown()) detail.textContent = error.message;
      return;
    }
    if (!shown()) return;  // left while the answer was on its way
    if (job.spec.repair) {  // a repair job is shown on its recording's page (recordings.js)
      location.replace(`#/recordings/${job.spec.repair.recording_id}/repairs/${id}`); return;
    }
    status.textContent = job.status; status.className = `status ${job.status}`;
    bar.value = job.progress;
    detail.textContent = job.error ? `— ${job.error}` : `attempt ${job.attempts}`;
    cancel.hidden = TERMINAL.has(job.status);
    if (job.name) root.querySelector(".job-title").textContent = `Job ${id}: ${job.name}`;
    const runBody = root.querySelector(".run-table tbody");  // filled once per job page
    if (!runBody.dataset.filled) { runBody.dataset.filled = "1"; await runTable(root, job.spec); }
    if (job.status === "succeeded") await drawResult(id, root, shown, job.spec);
    else if (!TERMINAL.has(job.status)) later(poll, 800);
  }
  poll();
}

/* What was run, from the job's validated spec (particles and resampling where the method's
   schema takes them: old stored Kalman specs still carry a particle count they never used). */
async function runTable(root, spec) {
  const tbody = root.querySelector(".run-table tbody");
  if (!spec) return;
  const f = spec.filter, scene = spec.scene;
  const planar = scene.noise_std_px === undefined;  // a 3D (pinhole) scene has pixel noise
  const rows = [["method", f.method]];
  const taken = await methodFields({ method: f.method, particles: f.particles,
                                     resampling: f.resampling });
  if ("particles" in taken && f.particles !== undefined) {
    rows.push(["particles", f.particles], ["resampling", f.resampling]);
  }
  rows.push(["motion model", motionText(f, planar)]);
  if (f.gap_fill !== undefined) rows.push(["gap fill", f.gap_fill]);
  let smoother = f.smoother || "none";
  if (smoother === "ffbsi" && f.smoother_trajectories) smoother += ` (${f.smoother_trajectories} trajectories)`;
  if (smoother === "fixed_lag") smoother += ` (lag ${f.smoother_lag_frames} frames)`;
  rows.push(["smoother", smoother], ["seed", spec.seed]);
  const own = scene.cameras.filter((c) => (c.noise_std_rad ?? c.noise_std_px ?? null) !== null);
  rows.push(["noise", (planar ? angleText(scene.noise_std_rad) : `${scene.noise_std_px} px`) +
    (own.length ? ` (${own.length} camera(s) have their own)` : "")]);
  rows.push(["scene", sceneText(scene, planar, specMarkers(scene))]);
  if (spec.min_crossing_angle_deg !== undefined) {
    rows.push(["min crossing angle", `${spec.min_crossing_angle_deg}°`]);
  }
  tbody.replaceChildren();
  for (const [name, value] of rows) {
    const row = tbody.insertRow(); row.dataset.field = name;
    cell(row, name); cell(row, String(value));
  }
}

/* The motion model a run's filter used, from its spec (the fields its method takes there):
   none for a per-frame triangulation, the body's noise for the rigid filter, the data's choice
   for motion_noise "selected" (the result's summary.motion_selection names it: motionChosen). */
function motionText(f, planar) {
  // Each model's own level fields (engine.motion_models.MOTION_MODELS; the spec's field docs)
  const levels = {
    random_walk: () => `step ${f.process_noise_m} m`,
    constant_velocity: () => `accel ${f.accel_noise_m_s2} m/s²`,
    ornstein_uhlenbeck: () =>
      `velocity std ${f.velocity_std_m_s} m/s, time constant ${f.velocity_time_constant_s} s`,
  };
  const level = levels[f.motion_model];
  const perMarker = f.motion_model === undefined ? null
    : `${f.motion_model} (${level ? level() : "level not shown"})`;
  if (f.method === "triangulate") return "none (per-frame triangulation)";
  if (f.method === "rigid") {
    const body = `rigid body, constant velocity (accel ${f.accel_noise_m_s2} m/s², angular ` +
      `${f.angular_accel_noise_rad_s2} rad/s², ${f.rigid_noise} noise)`;
    return f.rigid_markers && perMarker ? `${body}; the other markers: ${perMarker}` : body;
  }
  if (f.motion_noise === "selected") return "chosen by the data (motion_noise selected)";
  return perMarker ?? "none";
}

function motionChosen(root, result) {
  const chosen = result.motion_selection;
  const row = root.querySelector('.run-table tr[data-field="motion model"] td:nth-child(2)');
  if (!chosen || !row) return;
  const level = `${chosen.level_field} ${Number(chosen.level.toPrecision(3))} ${chosen.level_unit}`;
  row.textContent = `${chosen.motion_model} (${level}), chosen by the data (motion_noise selected)`;
}

/* The markers a spec names (null where only the result knows: sceneMarkers fills it in). */
function specMarkers(scene) {
  if (scene.recording) return (scene.recording.bearings_rad || scene.recording.centroids_px)[0].length;
  if (scene.motion && scene.motion.kind === "explicit") return scene.motion.positions_m[0].length;
  if (scene.body && scene.body.kind === "markers") return scene.body.offsets_m.length;
  return null;
}

function sceneText(scene, planar, markers) {
  const blocking = planar ? `${scene.obstacles.length} obstacles` : `${(scene.occluders || []).length} occluders`;
  const count = markers === null ? "markers" : `${markers} markers`;
  return `${scene.cameras.length} cameras, ${blocking}, ` +
    `${scene.recording ? `a recording (${count})` : count}, ${scene.frames} frames`;
}

/* The run table's scene row with the result's marker count (the one definition). */
function sceneMarkers(root, spec, result) {
  const row = root.querySelector('.run-table tr[data-field="scene"] td:nth-child(2)');
  if (!row || !spec || result.marker_count === undefined || result.marker_count === null) return;
  row.textContent = sceneText(spec.scene, spec.scene.noise_std_px === undefined, result.marker_count);
}

async function drawResult(id, root, shown, spec) {
  // One downsampled response (at most MAX_POINTS frame bins) keeps big jobs responsive.
  const ov = await api(`/jobs/${id}/overview?max_frames=${MAX_POINTS}`);
  if (!shown()) return;  // the job's page was left while the answer was on its way
  const result = ov.summary;
  root.querySelector(".result").hidden = false;
  sceneMarkers(root, spec, result);
  motionChosen(root, result);
  summaryTable(root, result);
  checks(root, result);
  downloads(root, id);
  const sceneView = new SceneView(root, id, ov);
  sceneView.draw();
  if (ov.dimension === 3 && ov.room) {  // the room and camera views (issue 16): room3d.js
    import("/static/room3d.js").then((room) => shown() && room.showRoom(root, id, ov,
      root.querySelector("#frame-slider"), root.querySelector("#marker-select"), { api, authLink }))
      .catch((error) => { root.querySelector("#room-view").textContent = `3D view: ${error.message}`; });
  }
  errorPlot(root, ov, result);
  chronogram(root.querySelector("#chronogram-canvas"), ov, result.hypothesis_violations || [],
    result.observability_violations || [], result.inconsistent_frames || []);
  const essPlot = root.querySelector("#ess-plot");
  if (result.markers.some((m) => m.mean_ess !== null && m.mean_ess !== undefined)) {
    seriesPlot(essPlot, ov.frames, ov.ess, "ESS", { log: true });
  } else {  // a Kalman filter or a triangulation: no particles, no ESS (mean_ess null)
    essPlot.replaceChildren();
    essPlot.textContent = `No effective sample size: ${result.method} ran no particles here.`;
    essPlot.dataset.ess = "none";
  }
}

function smootherRan(result) { return Boolean(result.smoother) && result.smoother !== "none"; }

/* [key, "5 mm"] for each p_within_{r}mm of the result's markers, in the run's radii_mm order:
   the typed result (engine.summary.MarkerStats) names them, one per radius. */
function withinKeys(result) {
  const first = result.markers[0] || {};
  return Object.keys(first).filter((key) => /^p_within_.+mm$/.test(key))
    .map((key) => [key, `${key.slice("p_within_".length, -2)} mm`]);
}

function summaryTable(root, result) {
  const smoothed = smootherRan(result);
  const bound = result.markers.some((m) => m.pcrb_rmse_mm !== undefined && m.pcrb_rmse_mm !== null);
  const observability = result.markers.some((m) => m.unobservable_frames !== undefined);
  const columns = [["marker", (m) => `M${m.marker}`], ["ERM (mm)", (m) => fmt(m.mean_error_mm)]];
  if (smoothed) columns.push(["ERM smoothed (mm)", (m) => fmt(m.smoothed?.mean_error_mm)]);
  columns.push(["std (mm)", (m) => fmt(m.std_error_mm)]);
  for (const [key, radius] of withinKeys(result)) {  // one column per radius of the run
    columns.push([`P(≤${radius})`, (m) => pct(m[key])]);
    if (smoothed) columns.push([`P(≤${radius}) smoothed`, (m) => pct(m.smoothed?.[key])]);
  }
  if (bound) {
    columns.push(["RMSE (mm)", (m) => fmt(m.rmse_mm)], ["PCRB (mm)", (m) => fmt(m.pcrb_rmse_mm)]);
  }
  columns.push(["max occluded", (m) => m.max_occluded_cameras ?? "–"]);
  if (observability) columns.push(["unobservable frames", (m) => m.unobservable_frames ?? "–"]);
  const table = root.querySelector("#summary-table");
  const head = table.tHead.rows[0] || table.tHead.insertRow();
  head.replaceChildren();
  for (const [title] of columns) {
    const th = document.createElement("th"); th.textContent = title; head.append(th);
  }
  const tbody = table.tBodies[0];
  tbody.replaceChildren();
  for (const m of result.markers) {
    const row = tbody.insertRow();
    for (const [, value] of columns) cell(row, value(m));
  }
  table.dataset.smoothed = String(smoothed);
}

/* Both checks: the thesis' count check, and whether the geometry determines the position. */
function checks(root, result) {
  const v = result.hypothesis_violations || [];
  const count = root.querySelector(".hypothesis");
  count.classList.toggle("broken", !result.hypothesis_holds);
  count.textContent = "Thesis' count check (every marker seen by at least 2 cameras): " +
    (result.hypothesis_holds ? "holds in every frame."
      : `breaks in ${v.length} frames (${frameRuns(v)}).`);
  consistencyCheck(root, result);
  const geometric = root.querySelector(".observability");
  if (result.observable_holds === undefined) {
    geometric.textContent = "Geometric observability: not computed for this result.";
    return;
  }
  const u = result.observability_violations || [];
  const angle = result.min_crossing_angle_deg;
  geometric.classList.toggle("broken", !result.observable_holds);
  geometric.textContent = `Geometric observability (two seeing cameras' lines of sight ` +
    `crossing at ${angle}° or more): ` + (result.observable_holds
    ? "every marker's position is determined in every frame."
    : `some marker's position is undetermined in ${u.length} frames (${frameRuns(u)}).`);
}
/* The filter's own consistency test (issue 15): the frames whose measurements its prediction
   does not explain (normalised innovations beyond the chi-square 0.1 % tail), and the frames
   where the rigid filter re-initialised from the triangulated markers. */
function consistencyCheck(root, result) {
  let line = root.querySelector(".consistency");
  if (!line) {
    line = document.createElement("p"); line.className = "check consistency";
    root.querySelector(".observability").after(line);
  }
  const frames = result.inconsistent_frames;
  if (frames === undefined || frames === null) {
    line.textContent = "Filter consistency: not computed for this result."; return;
  }
  const reinit = (result.consistency && result.consistency.reinitialised_frames) || [];
  line.classList.toggle("broken", frames.length > 0);
  line.dataset.inconsistentFrames = String(frames.length);
  line.textContent = "Filter consistency (its prediction explains the measurements): " +
    (frames.length === 0 ? "consistent in every frame."
      : `filter inconsistent in ${frames.length} frames (${frameRuns(frames)}): ` +
        "motion faster than the model?") +
    (reinit.length ? ` Re-initialised from triangulation at frames ${reinit.join(", ")}.` : "");
}

function downloads(root, id) {
  const list = root.querySelector(".downloads");
  const links = [["result (JSON)", `/jobs/${id}/result`]];
  for (const kind of ["errors", "trajectories", "occlusions", "ess"]) {
    links.push([`${kind} (CSV)`, `/jobs/${id}/${kind}?format=csv`]);
  }
  for (const name of ["scene", "trajectories", "errors", "chronogram", "ess"]) {
    links.push([`${name} (PNG)`, `/jobs/${id}/figures/${name}.png`]);
  }
  for (const [label, href] of links) {
    const a = document.createElement("a");
    a.href = href; a.textContent = label;
    authLink(a, href.includes("format=csv") ? `job-${id}-${label.split(" ")[0]}.csv` : null);
    const li = document.createElement("li"); li.append(a); list.append(li);
  }
}

function meanOverMarkers(values) {
  return values.map((row) => {
    const ok = row.filter((v) => v !== null && v !== undefined && Number.isFinite(v));
    return ok.length ? ok.reduce((x, y) => x + y, 0) / ok.length : null;
  });
}

/* Filtered errors per marker, the radius line, and when the result has them the smoothed
   errors (toggle) and the PCRB (mean over markers, toggle). */
function errorPlot(root, ov, result) {
  const target = root.querySelector("#errors-plot");
  const radius = result.radii_mm ? result.radii_mm[0] : 100;
  const markers = ov.errors_mm.length ? ov.errors_mm[0].length : 0;
  const smoothed = smootherRan(result) && ov.smoothed_errors_mm;
  const groups = { filtered: [], smoothed: [], pcrb: [] };
  const extras = [{ label: `${radius} mm`, values: ov.frames.map(() => radius), stroke: "#000",
    dash: [4, 4], width: 1 }];
  for (let m = 0; m < markers; m++) groups.filtered.push(1 + m);
  if (smoothed) {
    for (let m = 0; m < markers; m++) {
      groups.smoothed.push(1 + markers + extras.length);
      extras.push({ label: `M${m + 1} smoothed`, values: ov.smoothed_errors_mm.map((r) => r[m]),
        stroke: colour(m), dash: [6, 3], width: 1.5, group: "smoothed" });
    }
  }
  const strict = result.pcrb && result.pcrb.strict_bound;
  if (ov.pcrb_rmse_mm) {
    groups.pcrb.push(1 + markers + extras.length);
    extras.push({ label: strict ? "PCRB (mean over markers)" : "PCRB reference (mean over markers)",
      values: meanOverMarkers(ov.pcrb_rmse_mm), stroke: "#444", dash: [10, 3, 2, 3], width: 2.5,
      group: "pcrb" });
    if (smoothed && ov.pcrb_smoothed_rmse_mm) {
      groups.smoothed.push(1 + markers + extras.length);
      extras.push({ label: "PCRB smoothing (mean)", values: meanOverMarkers(ov.pcrb_smoothed_rmse_mm),
        stroke: "#888", dash: [10, 3, 2, 3], width: 2.5, group: "smoothed" });
    }
  }
  const toggles = { smoothed: root.querySelector("#show-smoothed"), pcrb: root.querySelector("#show-pcrb") };
  const plot = seriesPlot(target, ov.frames, ov.errors_mm, "error (mm)", {
    extras: extras.map((e) => ({ ...e, show: !e.group || toggles[e.group].checked })),
  });
  const note = root.querySelector(".pcrb-note");
  note.textContent = result.pcrb && result.pcrb.note ? `PCRB: ${result.pcrb.note}.` : "";
  for (const [name, box] of Object.entries(toggles)) {
    box.closest("label").hidden = groups[name].length === 0;
    box.onchange = () => {
      for (const i of groups[name]) plot.setSeries(i, { show: box.checked });
      mark();
    };
  }
  function mark() {
    target.dataset.series = String(plot.series.slice(1).filter((s) => s.show).length);
    target.dataset.smoothed = groups.smoothed.length ? String(toggles.smoothed.checked) : "none";
    target.dataset.pcrb = groups.pcrb.length ? String(toggles.pcrb.checked) : "none";
  }
  mark();
}

/* values: frame-major [bin][marker]; frames: the bins' first frames */
function seriesPlot(target, frames, values, label, options = {}) {
  const markers = values.length ? values[0].length : 0;
  const data = [frames];
  const lines = [{ label: "frame" }];
  for (let m = 0; m < markers; m++) {
    data.push(values.map((row) => {
      const v = row[m];
      return v === null || v === undefined || (options.log && v <= 0) ? null : v;
    }));
    lines.push({ label: `M${m + 1}`, stroke: colour(m), width: 1 });
  }
  for (const extra of options.extras || []) {
    data.push(extra.values);
    lines.push({ label: extra.label, stroke: extra.stroke, dash: extra.dash, width: extra.width,
      show: extra.show !== false });
  }
  const width = Math.max(400, target.clientWidth || 900);
  target.replaceChildren();
  const plot = new uPlot({
    width, height: 260, series: lines,
    scales: { x: { time: false }, y: options.log ? { distr: 3 } : {} },
    axes: [{ label: "frame" }, { label }],
  }, data, target);
  target.dataset.series = String(lines.slice(1).filter((l) => l.show !== false).length);
  target.dataset.points = String(frames.length);
  return plot;
}

/* Cameras not seeing each marker (shade), the frames breaking the thesis' count check (red
   ticks, top row), the frames where some marker is not observable (purple ticks, second row),
   the frames where the filter is inconsistent (orange ticks, third row) and, per cell, a
   purple stripe where that marker's position is not determined. */
function chronogram(canvas, ov, broken, unobservableFrames, inconsistentFrames = []) {
  const ctx = canvas.getContext("2d");
  const bins = ov.frames.length, frames = ov.frame_count;
  const markers = ov.cameras_not_seeing.length ? ov.cameras_not_seeing[0].length : 0;
  const cameras = ov.cameras_m.length;
  const left = 40, top = 37, width = canvas.width - left - 10;
  const rowHeight = Math.max(2, Math.floor((canvas.height - top - 24) / Math.max(1, markers)));
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  let cells = 0, unobservable = 0, single = 0;
  for (let b = 0; b < bins; b++) {
    const x0 = left + (ov.frames[b] * width) / frames;
    const x1 = left + ((b + 1 < bins ? ov.frames[b + 1] : frames) * width) / frames;
    for (let m = 0; m < markers; m++) {
      const shade = Math.round(255 * (1 - ov.cameras_not_seeing[b][m] / cameras));
      const y = top + m * rowHeight, h = rowHeight - (rowHeight > 4 ? 1 : 0);
      ctx.fillStyle = `rgb(${shade}, ${Math.round(shade * 0.85)}, ${Math.round(shade * 0.6)})`;
      ctx.fillRect(x0, y, Math.max(1, x1 - x0), h);
      cells++;
      if (ov.observable && ov.observable[b][m] === false) {
        ctx.fillStyle = "#7b1fa2";
        ctx.fillRect(x0, y + h * 0.55, Math.max(1, x1 - x0), Math.max(1, h * 0.45));
        unobservable++;
      }
      if (ov.dimension === 3 && cameras - ov.cameras_not_seeing[b][m] === 1) {  // on a ray only
        ctx.fillStyle = "#00838f";
        ctx.fillRect(x0, y, Math.max(1, x1 - x0), Math.max(1, h * 0.4));
        single++;
      }
    }
  }
  ctx.fillStyle = "#333"; ctx.font = "11px sans-serif";
  const labelEvery = Math.max(1, Math.ceil(12 / rowHeight));  // labels 12 px apart at least
  for (let m = 0; m < markers; m += labelEvery) {
    ctx.fillText(`M${m + 1}`, 4, top + m * rowHeight + Math.min(rowHeight, 12) * 0.8);
  }
  ctx.font = "9px sans-serif";
  ctx.fillText("count", 4, 9); ctx.fillText("geom.", 4, 20); ctx.fillText("filter", 4, 31);
  const tick = Math.max(1, width / frames);
  ctx.fillStyle = "#c62828";
  for (const k of broken) ctx.fillRect(left + (k * width) / frames, 2, tick, 8);
  ctx.fillStyle = "#7b1fa2";
  for (const k of unobservableFrames) ctx.fillRect(left + (k * width) / frames, 13, tick, 8);
  ctx.fillStyle = "#ef6c00";
  for (const k of inconsistentFrames) ctx.fillRect(left + (k * width) / frames, 24, tick, 8);
  ctx.fillStyle = "#333"; ctx.font = "11px sans-serif";
  ctx.fillText("frame 0", left, top + markers * rowHeight + 14);
  ctx.fillText(`${frames - 1}`, left + width - 30, top + markers * rowHeight + 14);
  canvas.dataset.cells = String(cells);
  canvas.dataset.broken = String(broken.length);
  canvas.dataset.unobservableFrames = String(unobservableFrames.length);
  canvas.dataset.unobservableCells = String(unobservable);
  canvas.dataset.singleCameraCells = String(single);
  canvas.dataset.inconsistentFrames = String(inconsistentFrames.length);
}

class SceneView {
  constructor(root, id, ov) {
    this.id = id; this.ov = ov;
    this.canvas = root.querySelector("#scene-canvas");
    this.slider = root.querySelector("#frame-slider");
    this.label = root.querySelector("#frame-label");
    this.select = root.querySelector("#marker-select");
    this.cloud = null; this.cloudFrame = null;
    this.markers = ov.truth_m.length ? ov.truth_m[0].length : 0;
    this.slider.max = String(ov.frames.length - 1);  // the slider walks the served bins
    for (let m = 0; m < this.markers; m++) this.select.add(new Option(`M${m + 1}`, String(m)));
    this.slider.addEventListener("input", () => this.draw());
    this.select.addEventListener("change", () => this.draw());
    this.axes = [0, 1];  // the world axes drawn: a 3D job picks top / front / side
    if (ov.dimension === 3) {
      const projection = root.querySelector("#projection-select");
      projection.closest("label").hidden = false;
      projection.addEventListener("change", () => {
        this.axes = projection.value.split(",").map(Number);
        this.layer = null; this.fitBounds(); this.draw(false);
      });
    }
    this.fitBounds();
  }

  fitBounds() {
    const xs = [], ys = [], [a, b] = this.axes;
    for (const c of this.ov.cameras_m) { xs.push(c[a]); ys.push(c[b]); }
    for (const row of this.ov.truth_m) {
      for (const p of row) if (p[0] !== null) { xs.push(p[a]); ys.push(p[b]); }
    }
    const pad = 1.0;
    this.x0 = Math.min(...xs) - pad; this.x1 = Math.max(...xs) + pad;
    this.y0 = Math.min(...ys) - pad; this.y1 = Math.max(...ys) + pad;
    this.scale = Math.min(this.canvas.width / (this.x1 - this.x0),
      this.canvas.height / (this.y1 - this.y0));
  }

  px(p) {
    const [a, b] = this.axes;
    return [(p[a] - this.x0) * this.scale, this.canvas.height - (p[b] - this.y0) * this.scale];
  }

  path(ctx, series, m, dash) {
    ctx.setLineDash(dash); ctx.beginPath();
    let started = false;
    for (const row of series) {
      const p = row[m];
      if (!p || p[0] === null) { started = false; continue; }
      const [x, y] = this.px(p);
      if (started) ctx.lineTo(x, y); else { ctx.moveTo(x, y); started = true; }
    }
    ctx.stroke(); ctx.setLineDash([]);
  }

  /* Obstacles and the full paths do not change with the frame: drawn once, then copied. */
  background() {
    if (this.layer) return this.layer;
    this.layer = document.createElement("canvas");
    this.layer.width = this.canvas.width; this.layer.height = this.canvas.height;
    const ctx = this.layer.getContext("2d");
    ctx.strokeStyle = "#111"; ctx.lineWidth = 4;
    for (const [a, b] of this.ov.obstacles_m) {
      ctx.beginPath(); ctx.moveTo(...this.px(a)); ctx.lineTo(...this.px(b)); ctx.stroke();
    }
    if (this.ov.room) {  // 3D occluders seen along the dropped axis: box edges, polygon outlines
      ctx.lineWidth = 2;
      for (const [a, b] of this.ov.room.occluders.box_edges_m) {
        ctx.beginPath(); ctx.moveTo(...this.px(a)); ctx.lineTo(...this.px(b)); ctx.stroke();
      }
      for (const polygon of this.ov.room.occluders.polygons_m) {
        ctx.beginPath(); polygon.forEach((p, i) => ctx[i ? "lineTo" : "moveTo"](...this.px(p)));
        ctx.closePath(); ctx.stroke();
      }
      ctx.strokeStyle = "rgba(198,40,40,.55)"; ctx.lineWidth = 1;  // the cameras' frusta
      this.ov.room.cameras.frustum_m.forEach((corners, c) => {
        const centre = this.ov.room.cameras.positions_m[c];
        ctx.beginPath();
        for (const corner of corners) { ctx.moveTo(...this.px(centre)); ctx.lineTo(...this.px(corner)); }
        corners.forEach((p, i) => ctx[i ? "lineTo" : "moveTo"](...this.px(p)));
        ctx.closePath(); ctx.stroke();
      });
    }
    ctx.lineWidth = 1;
    for (let m = 0; m < this.markers; m++) {
      ctx.strokeStyle = colour(m);
      this.path(ctx, this.ov.truth_m, m, []);
      this.path(ctx, this.ov.estimates_m, m, [4, 3]);
    }
    return this.layer;
  }

  async loadCloud(frame) {
    try {
      const cloud = await api(`/jobs/${this.id}/cloud?frame=${frame}`);
      if (cloud.frame !== this.cloudFrame) {
        this.cloud = cloud; this.cloudFrame = cloud.frame; this.draw(false);
      }
    } catch (error) { /* the cloud is optional */ }
  }

  draw(fetchCloud = true) {
    const ctx = this.canvas.getContext("2d");
    const bin = Number(this.slider.value);
    const k = this.ov.frames[bin];
    const chosen = Number(this.select.value || 0);
    this.label.textContent = String(k);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    const cameras = this.ov.cameras_m;
    const truth = this.ov.truth_m[bin][chosen];
    if (truth[0] !== null) {
      const visible = this.ov.visible[bin][chosen];
      cameras.forEach((c, i) => {
        ctx.strokeStyle = visible[i] ? "rgba(46,125,50,.7)" : "rgba(198,40,40,.6)";
        ctx.setLineDash(visible[i] ? [] : [5, 4]);
        ctx.beginPath(); ctx.moveTo(...this.px(c)); ctx.lineTo(...this.px(truth)); ctx.stroke();
      });
      ctx.setLineDash([]);
    }
    ctx.drawImage(this.background(), 0, 0);
    let particles = 0;
    if (this.cloud && this.cloud.particles_m.length) {
      for (const sample of this.cloud.particles_m) {
        sample.forEach((p, i) => {
          if (p[0] === null) return;
          ctx.fillStyle = colour(i); const [x, y] = this.px(p);
          ctx.fillRect(x - 0.75, y - 0.75, 1.5, 1.5); particles++;
        });
      }
    }
    for (let m = 0; m < this.markers; m++) {
      const t = this.ov.truth_m[bin][m], e = this.ov.estimates_m[bin][m];
      if (t[0] !== null) {
        ctx.fillStyle = colour(m); const [x, y] = this.px(t);
        ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fill();
      }
      ctx.strokeStyle = "#000"; const [x, y] = this.px(e);
      ctx.beginPath(); ctx.moveTo(x - 4, y - 4); ctx.lineTo(x + 4, y + 4);
      ctx.moveTo(x - 4, y + 4); ctx.lineTo(x + 4, y - 4); ctx.stroke();
    }
    cameras.forEach((c, i) => {
      const [x, y] = this.px(c);
      ctx.fillStyle = "#c62828"; ctx.fillRect(x - 5, y - 5, 10, 10);
      ctx.fillStyle = "#333"; ctx.fillText(`C${i + 1}`, x + 7, y - 7);
    });
    this.canvas.dataset.frame = String(k);
    this.canvas.dataset.particles = String(particles);
    this.canvas.dataset.cloudFrame = this.cloudFrame === null ? "" : String(this.cloudFrame);
    if (fetchCloud) this.loadCloud(k);
  }
}

/* ---------------- batches ---------------- */
function showBatch(id) {
  const root = mount("batch-template");
  root.querySelector(".batch-title").textContent = `Batch ${id}`;
  authLink(root.querySelector(".csv-link"), `batch-${id}.csv`).href = `/batches/${id}?format=csv`;
  const png = authLink(root.querySelector(".png-link"), null);
  png.href = `/batches/${id}/figures/study.png`;
  const metric = root.querySelector("#study-metric");
  const cancel = root.querySelector(".cancel-batch");
  const cancelled = root.querySelector(".cancel-result");
  let last = null, reference = null;
  metric.addEventListener("change", () => {
    png.href = `/batches/${id}/figures/study.png?metric=${metric.value}`;
    if (last) studyPlot(root, last, metric.value, reference);
  });
  cancel.addEventListener("click", async () => {
    cancel.disabled = true;
    try {
      const answer = await api(`/batches/${id}/cancel`, { method: "POST" });
      cancelled.textContent = `${answer.cancelled} queued job(s) cancelled, ` +
        `${answer.stopping} running job(s) stopping at their next frame`;
      clearTimers(); poll();
    } catch (error) { cancelled.textContent = error.message; cancel.disabled = false; }
  });
  const shown = currentView();
  async function poll() {
    let batch;
    try { batch = await api(`/batches/${id}`); } catch (error) {
      if (shown()) root.querySelector(".counts").textContent = error.message;
      return;
    }
    if (!shown()) return;  // left while the answer was on its way
    reference = await loadReference();
    if (!shown()) return;
    cancel.hidden = batch.done;
    if (batch.name) root.querySelector(".batch-title").textContent = `Batch ${id}: ${batch.name}`;
    const counts = Object.entries(batch.counts).map(([s, n]) => `${n} ${s}`).join(", ");
    root.querySelector(".counts").textContent = `${batch.job_count} jobs: ${counts}`;
    if (batch.table && batch.table.length) {
      last = batch; batchTable(root, batch); studyMetrics(metric, batch);
      png.href = `/batches/${id}/figures/study.png?metric=${metric.value}`;
      studyPlot(root, batch, metric.value, reference);
    }
    if (!batch.done) later(poll, 1500);
  }
  poll();
}

function batchTable(root, batch) {
  const head = root.querySelector("#batch-table thead");
  const body = root.querySelector("#batch-table tbody");
  const params = Object.keys(batch.sweep);
  const markers = Math.max(...batch.table.map((r) => r.markers.length));
  head.replaceChildren(); body.replaceChildren();
  const h = head.insertRow();
  for (const p of [...params, "jobs", "run time (s)"]) cell(h, p);
  for (let m = 1; m <= markers; m++) cell(h, `ERM${m} (mm)`);
  for (const row of batch.table) {
    const r = body.insertRow();
    for (const p of params) {
      const v = row.params[p];
      if (typeof v === "number" && p.endsWith("_rad")) cell(r, angleText(v));
      else if (v !== null && typeof v === "object") cell(r, JSON.stringify(v));
      else cell(r, typeof v === "number" && !Number.isInteger(v) ? v.toPrecision(4) : v);
    }
    cell(r, `${row.succeeded}/${row.jobs}`); cell(r, fmt(row.runtime_s_mean, 3));
    for (const m of row.markers) {
      cell(r, `${fmt(m.mean_error_mm_mean)} ± ${fmt(m.mean_error_mm_std)}`);
    }
  }
}

/* The thesis' own numbers (GET /studies/reference, from engine.thesis_reference), read once. */
let thesisReference = null;
async function loadReference() {
  if (!thesisReference) {
    thesisReference = api("/studies/reference").catch(() => {
      thesisReference = null;  // asked again next time (e.g. once a token is given)
      return null;
    });
  }
  return thesisReference;
}

const STUDY_FIELDS = { erm: "mean_error_mm", runtime: "runtime_s" };
/* A study metric's table field: "p5" -> "p_within_5mm" (one per radius of the batch's runs). */
function studyField(metric) {
  return STUDY_FIELDS[metric] ?? `p_within_${metric.slice(1)}mm`;
}

/* The metric menu's P(error <= r) entries: one per radius of the batch table's markers
   (p_within_{r}mm_mean, store.batches), smallest first; the choice is kept. */
function studyMetrics(select, batch) {
  const first = (batch.table[0].markers || [])[0] || {};
  const radii = Object.keys(first).map((key) => key.match(/^p_within_(.+)mm_mean$/))
    .filter(Boolean).map((match) => match[1]).sort((a, b) => Number(a) - Number(b));
  const now = [...select.options].filter((o) => o.value.startsWith("p")).map((o) => o.value.slice(1));
  if (!radii.length || radii.join() === now.join()) return;
  const chosen = select.value;
  for (const option of [...select.options]) if (option.value.startsWith("p")) option.remove();
  const runtime = select.querySelector('option[value="runtime"]');
  for (const radius of radii) select.insertBefore(new Option(`P(error ≤ ${radius} mm)`, `p${radius}`), runtime);
  select.value = [...select.options].some((o) => o.value === chosen) ? chosen : "erm";
}
const LOG_AXIS_SPAN = 50;  // as figures.study_figure: values spanning decades get a log axis

/* The thesis table for this sweep and metric, and its number(s) at each swept value. */
function thesisPoints(reference, parameter, field, values) {
  if (!reference) return null;
  const table = reference.tables.find((t) => t.parameter === parameter && t.metrics.includes(field));
  if (!table) return null;
  const numbers = values.map((v) => {
    const point = table.points.find((p) => (typeof p.value === "string" ? p.value === v
      : typeof v === "number" && Math.abs(p.value - v) <= 1e-9 * Math.abs(p.value)));
    return point ? point[field] : null;
  });
  return numbers.some((n) => n !== null) ? { table, numbers } : null;
}

const average = (xs) => xs.reduce((a, b) => a + b, 0) / xs.length;

function studyPlot(root, batch, metric, reference) {
  const target = root.querySelector("#study-plot");
  const parameter = Object.keys(batch.sweep)[0];
  const values = batch.table.map((r) => r.params[parameter]);
  const numeric = values.every((v) => typeof v === "number");
  const x = numeric ? values : values.map((_, i) => i);
  const order = x.map((_, i) => i).sort((a, b) => x[a] - x[b]);
  const field = studyField(metric);
  const data = [order.map((i) => x[i])];
  const series = [{ label: parameter }];
  const bands = [];
  let markers = 0;
  if (metric === "runtime") {
    data.push(order.map((i) => batch.table[i].runtime_s_mean));
    series.push({ label: "run time (s), mean over repeats", stroke: colour(0), width: 2 });
  } else {
    markers = Math.max(...batch.table.map((r) => r.markers.length));
    const perMarker = order.map((i) => batch.table[i].markers.map((m) => m[`${field}_mean`])
      .filter((v) => v !== null && v !== undefined));
    // The spread over markers (min to max) as a band, the mean over markers bold, each thin.
    data.push(perMarker.map((v) => (v.length ? Math.max(...v) : null)));
    series.push({ label: "max over markers", stroke: "rgba(31,119,180,0.35)", width: 1 });
    data.push(perMarker.map((v) => (v.length ? Math.min(...v) : null)));
    series.push({ label: "min over markers", stroke: "rgba(31,119,180,0.35)", width: 1 });
    bands.push({ series: [1, 2], fill: "rgba(31,119,180,0.15)" });
    data.push(perMarker.map((v) => (v.length ? average(v) : null)));
    series.push({ label: "mean over markers", stroke: "#1f77b4", width: 3, points: { show: true } });
    for (let m = 0; m < markers; m++) {
      data.push(order.map((i) => {
        const entry = batch.table[i].markers[m];
        return entry ? entry[`${field}_mean`] : null;
      }));
      series.push({ label: `M${m + 1}`, stroke: colour(m), width: 1, alpha: 0.5, show: false });
    }
  }
  // The thesis' numbers only over a batch on its planar presets (not a 3D lab batch).
  const thesis = batch.thesis_reference === false ? null
    : thesisPoints(reference, parameter, field, order.map((i) => values[i]));
  if (thesis) {
    data.push(thesis.numbers.map((n) => (n === null ? null : Array.isArray(n) ? average(n) : n)));
    series.push({ label: `thesis table ${thesis.table.table} (${thesis.table.conditions})`,
      stroke: "#000", width: 1.5, dash: [6, 4], spanGaps: true,
      points: { show: true, size: 9, fill: "#000" } });
  }
  target.replaceChildren();
  const angles = numeric && parameter.endsWith("_rad");
  const positive = numeric && x.length > 2 && Math.min(...x) > 0 &&
    Math.max(...x) / Math.min(...x) > LOG_AXIS_SPAN;
  const plot = new uPlot({
    width: Math.max(400, target.clientWidth || 900), height: 320, series, bands,
    scales: { x: { time: false, distr: positive ? 3 : 1, log: 10 } },
    axes: [angles ? { label: parameter, splits: () => data[0],  // ticks at the swept angles
      values: (u, ticks) => ticks.map((t) => piForm(t) || Number(t.toPrecision(3))) }
      : { label: parameter, values: numeric ? undefined : (u, ticks) =>
        ticks.map((t) => (Number.isInteger(t) ? values[order[t]] ?? "" : "")) },
    { label: root.querySelector("#study-metric").selectedOptions[0].textContent }],
  }, data, target);
  target.dataset.series = String(series.length - 1);
  target.dataset.points = String(x.length);
  target.dataset.markers = String(markers);
  target.dataset.band = String(bands.length > 0);
  target.dataset.xlog = String(plot.scales.x.distr === 3);
  target.dataset.reference = thesis ? `table ${thesis.table.table}` : "";
  target.dataset.referencePoints = thesis ? String(thesis.numbers.filter((n) => n !== null).length) : "0";
  root.querySelector(".thesis-note").textContent = thesis
    ? `Black dashed line and points: the thesis' own numbers (${thesis.table.title}; mean ` +
      `over its 8 markers, ${thesis.table.conditions}), ` +
      `from engine/thesis_reference.py. Its scene is not exactly ours (it gives no coordinates).`
    : "";
}

/* ---------------- routing ---------------- */
function route() {
  clearTimers();
  viewNumber += 1;
  const hash = location.hash || "#/";
  let match;
  if ((match = hash.match(/^#\/jobs\/(\d+)/))) showJob(Number(match[1]));
  else if ((match = hash.match(/^#\/batches\/(\d+)/))) showBatch(Number(match[1]));
  else if (hash.startsWith("#/new")) showSubmit();
  else if ((match = hash.match(/^#\/recordings\/(\d+)(?:\/repairs\/(\d+))?/))) {
    showRecording(Number(match[1]), match[2] ? Number(match[2]) : null);  // recordings.js
  } else if (hash.startsWith("#/recordings")) showRecordings();
  else showJobs();
}
window.addEventListener("hashchange", route);
setupToken();
route();
