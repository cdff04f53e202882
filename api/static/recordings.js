/* mocap-pf dashboard: recordings (issue 14). Upload a marker capture (C3D, TRC, CSV), see its
   gaps as a chronogram (marker x frame), run a repair job, see one marker's filled segment
   with its 95 % band against the measured samples, download the repaired file.
   Uses app.js's helpers (api, authFetch, authLink, mount, later, currentView, cell, fmt). */
"use strict";

const REPAIR_BAND_Z = 1.96;  // the band: posterior mean +- 1.96 std (95 %)

function showRecordings() {
  const root = mount("recordings-template");
  const tbody = root.querySelector("#recordings-table tbody");
  const form = root.querySelector("#upload-form");
  const problem = form.querySelector(".error");
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const file = form.querySelector("[name=file]").files[0];
    if (!file) { problem.textContent = "choose a file"; return; }
    const body = new FormData();
    body.append("file", file, file.name);
    problem.textContent = "uploading…";
    const response = await authFetch("/recordings", { method: "POST", body });
    const answer = await response.json().catch(() => ({}));
    if (!response.ok) { problem.textContent = answer.detail || response.status; return; }
    problem.textContent = "";
    location.hash = `#/recordings/${answer.id}`;
  });
  const shown = currentView();
  (async () => {
    let page;
    try { page = await api("/recordings?limit=100"); } catch (error) {
      if (shown()) root.querySelector(".list-error").textContent = error.message;
      return;
    }
    if (!shown()) return;
    for (const r of page.items) {
      const row = tbody.insertRow();
      row.dataset.recordingId = r.id;
      const link = document.createElement("a");
      link.href = `#/recordings/${r.id}`; link.textContent = r.id;
      row.insertCell().append(link);
      cell(row, r.name || ""); cell(row, r.format); cell(row, r.frame_count);
      cell(row, r.marker_count); cell(row, fmt(r.rate_hz, 0));
      cell(row, new Date(r.created_at).toLocaleString());
    }
  })();
}

/* One row per marker, one column per frame: measured (light), missing (red), filled by the
   repair (blue), still missing after it (red). */
function gapChronogram(canvas, recording, filled) {
  const ctx = canvas.getContext("2d");
  const frames = recording.frame_count, markers = recording.marker_count;
  const left = 70, top = 6, width = canvas.width - left - 8;
  const rowHeight = Math.max(2, Math.floor((canvas.height - top - 18) / Math.max(1, markers)));
  canvas.height = top + rowHeight * markers + 18;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const x = (t) => left + (t * width) / frames;
  let missing = 0, repaired = 0;
  ctx.font = `${Math.min(11, rowHeight)}px sans-serif`;
  ctx.textBaseline = "middle";
  recording.labels.forEach((label, m) => {
    const y = top + m * rowHeight, h = rowHeight - (rowHeight > 4 ? 1 : 0);
    ctx.fillStyle = "#e8f0e8"; ctx.fillRect(left, y, width, h);
    ctx.fillStyle = "#333"; ctx.fillText(label, 2, y + h / 2);
  });
  const index = new Map(recording.labels.map((label, m) => [label, m]));
  for (const gap of recording.gaps) {
    const m = index.get(gap.marker);
    const y = top + m * rowHeight, h = rowHeight - (rowHeight > 4 ? 1 : 0);
    for (let t = gap.start; t < gap.start + gap.length; t++) {
      const isFilled = filled && filled[m][t];
      ctx.fillStyle = isFilled ? "#1f6feb" : "#c62828";
      ctx.fillRect(x(t), y, Math.max(1, x(t + 1) - x(t)), h);
      missing += 1; if (isFilled) repaired += 1;
    }
  }
  ctx.fillStyle = "#65707c";
  ctx.fillText("frame 0", left, canvas.height - 8);
  ctx.fillText(String(frames - 1), left + width - 24, canvas.height - 8);
  canvas.dataset.missing = String(missing);
  canvas.dataset.filled = String(repaired);
}

/* The long CSV of a repaired capture (engine.formats.csv): per marker (in order of first
   appearance) and frame row, [x, y, z] mm (null: missing), filled, std_mm (null: none). */
function parseRepairedCsv(text, labels, frames) {
  const lines = text.trim().split(/\r?\n/);
  const header = lines[0].split(",");
  const col = (name) => header.indexOf(name);
  const [cf, cm, cx, cy, cz, cfl, cs] = ["frame", "marker", "x_mm", "y_mm", "z_mm", "filled",
    "std_mm"].map(col);
  const index = new Map(labels.map((label, m) => [label, m]));
  const empty = () => labels.map(() => new Array(frames).fill(null));
  const positions = [empty(), empty(), empty()];
  const filled = labels.map(() => new Array(frames).fill(false));
  const std = empty();
  let first = null;
  for (let i = 1; i < lines.length; i++) {
    const cells = lines[i].split(",");
    const frame = Number(cells[cf]);
    if (first === null) first = frame;
    const t = frame - first, m = index.get(cells[cm]);
    if (m === undefined || t < 0 || t >= frames) continue;
    [cx, cy, cz].forEach((c, k) => { positions[k][m][t] = cells[c] === "" ? null : Number(cells[c]); });
    filled[m][t] = cells[cfl] === "1";
    std[m][t] = cs >= 0 && cells[cs] !== "" ? Number(cells[cs]) : null;
  }
  return { positions, filled, std };
}

function repairPlot(target, repaired, m, axis) {
  const frames = repaired.filled[m].length;
  const xs = Array.from({ length: frames }, (_, t) => t);
  const value = repaired.positions[axis][m];
  const measured = xs.map((t) => (repaired.filled[m][t] ? null : value[t]));
  const mean = xs.map((t) => (repaired.filled[m][t] ? value[t] : null));
  const band = (sign) => xs.map((t) => {
    const s = repaired.std[m][t];
    return repaired.filled[m][t] && s !== null ? value[t] + sign * REPAIR_BAND_Z * s : null;
  });
  const upper = band(1), lower = band(-1);
  const axisName = "xyz"[axis];
  // Zoomed on the marker's longest filled run, with the measured samples around it.
  let best = [0, 0], start = null;
  for (let t = 0; t <= frames; t++) {
    const f = t < frames && repaired.filled[m][t];
    if (f && start === null) start = t;
    if (!f && start !== null) { if (t - start > best[1] - best[0]) best = [start, t]; start = null; }
  }
  const margin = Math.max(15, 2 * (best[1] - best[0]));
  const x0 = Math.max(0, best[0] - margin), x1 = Math.min(frames - 1, best[1] + margin);
  target.replaceChildren();
  const width = Math.max(400, target.clientWidth || 900);
  new uPlot({
    width, height: 300,
    scales: { x: { time: false, min: x0, max: x1 } },
    axes: [{ label: "frame" }, { label: `${axisName} (mm)` }],
    series: [
      { label: "frame" },
      { label: "measured", stroke: "#333", width: 0, points: { show: true, size: 4, fill: "#333" } },
      { label: "filled (posterior mean)", stroke: "#1f6feb", width: 2 },
      { label: "+1.96 std", stroke: "rgba(31,111,235,0.35)", width: 1 },
      { label: "-1.96 std", stroke: "rgba(31,111,235,0.35)", width: 1 },
    ],
    bands: [{ series: [3, 4], fill: "rgba(31,111,235,0.18)" }],
  }, [xs, measured, mean, upper, lower], target);
  const filledCount = repaired.filled[m].filter(Boolean).length;
  target.dataset.filled = String(filledCount);
  target.dataset.band = String(upper.filter((v) => v !== null).length);
  target.dataset.measured = String(measured.filter((v) => v !== null).length);
  target.dataset.window = `${x0}-${x1}`;
}

function showRecording(id, jobId) {
  const root = mount("recording-template");
  const title = root.querySelector(".recording-title");
  title.textContent = `Recording ${id}`;
  const info = root.querySelector(".recording-info");
  const canvas = root.querySelector("#gaps-canvas");
  const form = root.querySelector("#repair-form");
  const status = root.querySelector(".repair-status");
  const shown = currentView();
  let recording = null;
  const original = root.querySelector(".original-downloads");
  for (const fmtName of ["c3d", "trc", "csv"]) {
    const a = document.createElement("a");
    a.href = `/recordings/${id}/markers?format=${fmtName}`; a.textContent = fmtName.toUpperCase();
    authLink(a, `recording-${id}.${fmtName}`);
    original.append(a, " ");
  }
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const data = new FormData(form);
    const repair = { recording_id: id, method: data.get("method"),
      max_fill_std_mm: Number(data.get("max_fill_std_mm")) };
    if (data.get("max_gap_frames")) repair.max_gap_frames = Number(data.get("max_gap_frames"));
    try {
      const accepted = await api("/jobs", { method: "POST", body: JSON.stringify({
        name: `repair of recording ${id}`, repair }) });
      location.hash = `#/recordings/${id}/repairs/${accepted.id}`;
    } catch (error) { status.textContent = error.message; }
  });

  async function pollRepair() {
    let job;
    try { job = await api(`/jobs/${jobId}`); } catch (error) {
      if (shown()) status.textContent = error.message;
      return;
    }
    if (!shown()) return;
    status.textContent = `repair job ${jobId}: ${job.status}${job.error ? ` — ${job.error}` : ""}`;
    status.className = `repair-status status ${job.status}`;
    if (job.status === "succeeded") await drawRepair();
    else if (!TERMINAL.has(job.status)) later(pollRepair, 500);
  }

  async function drawRepair() {
    const summary = await api(`/jobs/${jobId}/result`);
    const response = await authFetch(`/jobs/${jobId}/repaired.csv`);
    if (!response.ok || !shown()) return;
    const repaired = parseRepairedCsv(await response.text(), summary.labels, summary.frame_count);
    if (recording) gapChronogram(canvas, recording, repaired.filled);
    const result = root.querySelector(".repair-result");
    result.hidden = false;
    const lost = summary.still_missing;
    root.querySelector(".repair-totals").textContent =
      `${summary.method}: filled ${summary.filled} of ${summary.missing} missing samples; ` +
      `still missing: ${lost.never_seen} never seen, ${lost.out_of_volume} out of volume, ` +
      `${lost.too_uncertain} too uncertain (std > ${fmt(summary.max_fill_std_mm, 0)} mm), ` +
      `${lost.not_fillable} not fillable (${fmt(summary.runtime_s, 2)} s)`;
    const tbody = root.querySelector("#repair-table tbody");
    tbody.replaceChildren();
    const select = root.querySelector("#repair-marker");
    select.replaceChildren();
    summary.markers.forEach((marker, m) => {
      if (!marker.missing) return;
      const row = tbody.insertRow();
      cell(row, marker.label); cell(row, marker.missing); cell(row, marker.filled);
      const left = marker.still_missing;
      cell(row, left.never_seen + left.out_of_volume + left.too_uncertain + left.not_fillable);
      cell(row, marker.model || "–"); cell(row, fmt(marker.fill_std_mm_median, 2));
      cell(row, fmt(marker.fill_std_mm_max, 2));
      if (marker.filled) select.add(new Option(marker.label, String(m)));
    });
    const axis = root.querySelector("#repair-axis");
    const plot = root.querySelector("#repair-plot");
    const draw = () => { if (select.value !== "") repairPlot(plot, repaired, Number(select.value), Number(axis.value)); };
    select.onchange = draw; axis.onchange = draw;
    draw();
    const links = root.querySelector(".repair-downloads");
    links.replaceChildren();
    for (const fmtName of ["c3d", "trc", "csv"]) {
      const a = document.createElement("a");
      a.href = `/jobs/${jobId}/repaired.${fmtName}`; a.textContent = `repaired ${fmtName.toUpperCase()}`;
      a.className = `download-${fmtName}`;
      authLink(a, `job-${jobId}-repaired.${fmtName}`);
      links.append(a, " ");
    }
  }

  (async () => {
    try { recording = await api(`/recordings/${id}`); } catch (error) {
      if (!shown()) return;
      info.textContent = error.message;  // deleted: its repair jobs' results are still shown
      if (jobId) pollRepair();
      return;
    }
    if (!shown()) return;
    title.textContent = `Recording ${id}${recording.name ? `: ${recording.name}` : ""}`;
    const gapsLongest = Math.max(0, ...recording.markers.map((m) => m.longest_gap_frames));
    info.textContent = `${recording.format.toUpperCase()}, ${recording.marker_count} markers, ` +
      `${recording.frame_count} frames at ${fmt(recording.rate_hz, 0)} Hz; ` +
      `${(100 * recording.missing_fraction).toFixed(1)} % missing in ` +
      `${recording.gaps.length} gaps (longest ${gapsLongest} frames)`;
    gapChronogram(canvas, recording, null);
    if (recording.repairs.length) {  // its repair jobs, each a link to this page with it
      const list = document.createElement("p");
      list.className = "repair-list";
      list.append("Repairs: ");
      for (const job of recording.repairs) {
        const a = document.createElement("a");
        a.href = `#/recordings/${id}/repairs/${job.id}`;
        a.textContent = `job ${job.id} (${job.status})`;
        list.append(a, " ");
      }
      form.append(list);
    }
    if (jobId) pollRepair();
  })();
}
