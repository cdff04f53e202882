/* The room and the camera views of a 3D job (issue 16), loaded by app.js with import() only
   for a 3D job. three.js is vendored under /static/vendor/three (ES modules, no build step;
   the import map in index.html resolves "three" for its OrbitControls addon).

   Everything geometric comes from the server (GET /jobs/{id}/overview's `room`, /cloud and
   /camera_view): the frusta and the projections are computed there with the job's own pinhole
   sensor, so nothing here re-implements a projection. World axes: z up, metres. */

const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
  "#7f7f7f", "#bcbd22", "#17becf"];
export function markerColour(m, markers) {
  if (markers <= 10) return COLOURS[m % 10];
  return `hsl(${Math.round((300 * m) / Math.max(1, markers - 1))}, 70%, 45%)`;
}
const SEEN = "#2e7d32", OCCLUDED = "#c62828";


function finite(p) { return p && p[0] !== null && p[1] !== null && p[2] !== null; }

/* The interactive room (three.js, WebGL). Returns null when WebGL is not available (the
   page's orthographic views remain). */
async function buildRoom(container, ov, markerSelect) {
  const probe = document.createElement("canvas");
  if (!(probe.getContext("webgl2") || probe.getContext("webgl"))) return null;
  const THREE = await import("three");
  const { OrbitControls } = await import("/static/vendor/three/OrbitControls.js");
  const width = container.clientWidth || 640, height = Math.round(width * 0.62);
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setSize(width, height);
  renderer.setClearColor(0xffffff);
  container.replaceChildren(renderer.domElement);
  const canvas = renderer.domElement;
  canvas.id = "room-canvas"; canvas.setAttribute("aria-label", "room");
  const scene = new THREE.Scene();
  const room = ov.room, cameras = room.cameras.positions_m;
  const markers = ov.truth_m.length ? ov.truth_m[0].length : 0;

  // The view: looking at the markers' mean from outside the camera ring, z up.
  const points = [...cameras];
  for (const row of ov.truth_m) for (const p of row) if (finite(p)) points.push(p);
  const lo = [0, 1, 2].map((i) => Math.min(...points.map((p) => p[i])));
  const hi = [0, 1, 2].map((i) => Math.max(...points.map((p) => p[i])));
  const centre = [0, 1, 2].map((i) => (lo[i] + hi[i]) / 2);
  const span = Math.max(hi[0] - lo[0], hi[1] - lo[1], 1);
  const view = new THREE.PerspectiveCamera(45, width / height, span / 100, span * 20);
  view.up.set(0, 0, 1);
  view.position.set(centre[0] + 0.9 * span, centre[1] - 1.1 * span, centre[2] + 0.8 * span);
  const controls = new OrbitControls(view, canvas);
  controls.target.set(centre[0], centre[1], Math.max(0, lo[2]));
  controls.update();

  const grid = new THREE.GridHelper(Math.ceil(span * 1.2), Math.ceil(span * 1.2), 0xbbbbbb, 0xe5e5e5);
  grid.rotation.x = Math.PI / 2;  // GridHelper lies in x-z; the floor here is x-y
  grid.position.set(centre[0], centre[1], 0);
  scene.add(grid, new THREE.AxesHelper(0.5));

  const segments = (pairs, colour, opacity = 1) => {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.Float32BufferAttribute(pairs.flat(2), 3));
    const material = new THREE.LineBasicMaterial({ color: colour, transparent: opacity < 1, opacity });
    return new THREE.LineSegments(geometry, material);
  };

  // Cameras: a small cube at the centre, the frustum to the image rectangle.
  const frustum = [];
  room.cameras.frustum_m.forEach((corners, c) => {
    for (let k = 0; k < 4; k++) {
      frustum.push([cameras[c], corners[k]], [corners[k], corners[(k + 1) % 4]]);
    }
    const body = new THREE.Mesh(new THREE.BoxGeometry(0.12, 0.12, 0.12),
      new THREE.MeshBasicMaterial({ color: 0xc62828 }));
    body.position.set(...cameras[c]);
    scene.add(body);
  });
  scene.add(segments(frustum, 0xc62828));

  // Occluders: box edges, polygons as translucent panels with their outline.
  if (room.occluders.box_edges_m.length) scene.add(segments(room.occluders.box_edges_m, 0x111111));
  for (const polygon of room.occluders.polygons_m) {
    const fan = [];
    for (let k = 1; k + 1 < polygon.length; k++) fan.push(polygon[0], polygon[k], polygon[k + 1]);
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.Float32BufferAttribute(fan.flat(), 3));
    scene.add(new THREE.Mesh(geometry, new THREE.MeshBasicMaterial({
      color: 0x555555, transparent: true, opacity: 0.25, side: THREE.DoubleSide,
      depthWrite: false })));
    scene.add(segments(polygon.map((p, k) => [p, polygon[(k + 1) % polygon.length]]), 0x111111));
  }

  // True paths (solid) and estimated paths (lighter), broken where there is no sample.
  for (let m = 0; m < markers; m++) {
    for (const [series, opacity] of [[ov.truth_m, 1], [ov.estimates_m, 0.45]]) {
      const pairs = [];
      for (let b = 1; b < series.length; b++) {
        const a = series[b - 1][m], p = series[b][m];
        if (finite(a) && finite(p)) pairs.push([a, p]);
      }
      if (pairs.length) scene.add(segments(pairs, markerColour(m, markers), opacity));
    }
  }

  // What moves with the slider: markers (truth spheres, estimate crosses), the particle cloud,
  // the lines of sight to the chosen marker.
  const size = Math.max(0.02, span / 150);
  const truthMeshes = [], estimateMeshes = [];
  for (let m = 0; m < markers; m++) {
    const truth = new THREE.Mesh(new THREE.SphereGeometry(size, 12, 8),
      new THREE.MeshBasicMaterial({ color: markerColour(m, markers) }));
    const estimate = new THREE.Mesh(new THREE.OctahedronGeometry(size * 0.8),
      new THREE.MeshBasicMaterial({ color: 0x000000, wireframe: true }));
    truthMeshes.push(truth); estimateMeshes.push(estimate); scene.add(truth, estimate);
  }
  let sight = null, cloud = null;
  const render = () => renderer.render(scene, view);
  controls.addEventListener("change", render);

  return {
    canvas,
    setFrame(bin, chosen, particles) {
      for (let m = 0; m < markers; m++) {
        const t = ov.truth_m[bin][m], e = ov.estimates_m[bin][m];
        truthMeshes[m].visible = finite(t); if (finite(t)) truthMeshes[m].position.set(...t);
        estimateMeshes[m].visible = finite(e); if (finite(e)) estimateMeshes[m].position.set(...e);
      }
      if (sight) { scene.remove(sight); sight.geometry.dispose(); sight = null; }
      const truth = ov.truth_m[bin][chosen];  // no truth (a recording): sight to the estimate
      const target = finite(truth) ? truth : ov.estimates_m[bin][chosen];
      let seen = 0;
      if (finite(target)) {
        const geometry = new THREE.BufferGeometry(), positions = [], colours = [];
        const visible = ov.visible[bin][chosen];
        cameras.forEach((c, i) => {
          const colour = new THREE.Color(visible[i] ? SEEN : OCCLUDED);
          positions.push(...c, ...target); colours.push(...colour.toArray(), ...colour.toArray());
          if (visible[i]) seen++;
        });
        geometry.setAttribute("position", new THREE.Float32BufferAttribute(positions, 3));
        geometry.setAttribute("color", new THREE.Float32BufferAttribute(colours, 3));
        sight = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true }));
        scene.add(sight);
      }
      if (cloud) { scene.remove(cloud); cloud.geometry.dispose(); cloud = null; }
      let count = 0;
      if (particles && particles.length) {
        const positions = [], colours = [];
        for (const sample of particles) {
          sample.forEach((p, m) => {
            if (!finite(p)) return;
            positions.push(...p); colours.push(...new THREE.Color(markerColour(m, markers)).toArray());
            count++;
          });
        }
        const geometry = new THREE.BufferGeometry();
        geometry.setAttribute("position", new THREE.Float32BufferAttribute(positions, 3));
        geometry.setAttribute("color", new THREE.Float32BufferAttribute(colours, 3));
        cloud = new THREE.Points(geometry, new THREE.PointsMaterial({
          size: 2, sizeAttenuation: false, vertexColors: true }));
        scene.add(cloud);
      }
      render();
      canvas.dataset.frameBin = String(bin);
      canvas.dataset.seen = String(seen);
      canvas.dataset.particles = String(count);
      const first = ov.truth_m[bin][0];
      canvas.dataset.marker = finite(first) ? first.map((v) => v.toFixed(4)).join(",") : "";
    },
  };
}

/* One camera's image at one frame: the image rectangle, measured centroids with a 3-sigma
   circle (at least 2 px on screen), the projections of the truth (circles) and of the estimate
   (crosses), markers the camera did not see in grey (occluded: dark, out of view: light).
   `zoom`: the window is the markers' bounding box (with a margin) instead of the image. */
function drawCameraView(canvas, view, zoom = false) {
  const ctx = canvas.getContext("2d");
  const [w, h] = view.image_size_px;
  const pad = 10;
  let [u0, v0, u1, v1] = [0, 0, w, h];
  const drawn = [...view.truth_px, ...view.estimate_px, ...view.measured_px]
    .filter((p) => p && p[0] !== null);
  if (zoom && drawn.length) {
    u0 = Math.min(...drawn.map((p) => p[0])); u1 = Math.max(...drawn.map((p) => p[0]));
    v0 = Math.min(...drawn.map((p) => p[1])); v1 = Math.max(...drawn.map((p) => p[1]));
    const margin = Math.max(5, 0.15 * Math.max(u1 - u0, v1 - v0));
    u0 -= margin; u1 += margin; v0 -= margin; v1 += margin;
  }
  const scale = Math.min((canvas.width - 2 * pad) / (u1 - u0), (canvas.height - 2 * pad) / (v1 - v0));
  const x = (u) => pad + (u - u0) * scale, y = (v) => pad + (v - v0) * scale;  // rows grow down
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = "#fafafa"; ctx.fillRect(x(0), y(0), w * scale, h * scale);
  ctx.strokeStyle = "#111"; ctx.lineWidth = 1.5; ctx.strokeRect(x(0), y(0), w * scale, h * scale);
  ctx.lineWidth = 1;
  const markers = view.truth_px.length;
  let centroids = 0;
  for (let m = 0; m < markers; m++) {
    // not seen: light grey and dashed (the palette's own grey, M8, stays solid)
    const colour = view.seen[m] ? markerColour(m, markers) : view.occluded[m] ? "#9e9e9e" : "#d0d0d0";
    ctx.strokeStyle = colour; ctx.fillStyle = colour; ctx.setLineDash(view.seen[m] ? [] : [3, 2]);
    const t = view.truth_px[m], e = view.estimate_px[m], z = view.measured_px[m];
    if (t && t[0] !== null) {
      ctx.beginPath(); ctx.arc(x(t[0]), y(t[1]), 6, 0, 2 * Math.PI); ctx.stroke();
      ctx.fillText(`M${m + 1}`, x(t[0]) + 8, y(t[1]) - 6);
    }
    if (e && e[0] !== null) {
      const [ex, ey] = [x(e[0]), y(e[1])];
      ctx.beginPath(); ctx.moveTo(ex - 4, ey - 4); ctx.lineTo(ex + 4, ey + 4);
      ctx.moveTo(ex - 4, ey + 4); ctx.lineTo(ex + 4, ey - 4); ctx.stroke();
    }
    if (z && z[0] !== null) {
      ctx.beginPath(); ctx.arc(x(z[0]), y(z[1]), 2, 0, 2 * Math.PI); ctx.fill();
      ctx.beginPath();
      ctx.arc(x(z[0]), y(z[1]), Math.max(2.5, 3 * view.noise_std_px * scale), 0, 2 * Math.PI);
      ctx.stroke();
      centroids++;
    }
  }
  ctx.setLineDash([]); ctx.fillStyle = "#333";
  ctx.fillText(`C${view.camera + 1}, frame ${view.frame}: ${centroids} of ${markers} markers seen` +
    (zoom ? ` (zoomed: ${Math.round(u1 - u0)} px wide)` : ""), pad + 4, pad + 12);
  canvas.dataset.frame = String(view.frame);
  canvas.dataset.camera = String(view.camera);
  canvas.dataset.centroids = String(centroids);
  canvas.dataset.occluded = String(view.occluded.filter(Boolean).length);
  canvas.dataset.zoom = String(zoom);
}

/* The room card of a 3D job: the three.js room (or a note when WebGL is missing) and the
   camera view, both following the page's frame slider and marker choice. `api` is the page's
   authenticated JSON fetch, `authLink` its download link (both from app.js). */
export async function showRoom(root, id, ov, slider, markerSelect, { api, authLink }) {
  const getJson = api;
  const card = root.querySelector(".room");
  card.hidden = false;
  const container = card.querySelector("#room-view");
  const cameraSelect = card.querySelector("#camera-select");
  const cameraCanvas = card.querySelector("#camera-canvas");
  const figureLink = card.querySelector(".camera-figure");
  const zoom = card.querySelector("#camera-zoom");
  if (figureLink) authLink(figureLink, null);
  const cameraCount = ov.room.cameras.positions_m.length;
  for (let c = 0; c < cameraCount; c++) cameraSelect.add(new Option(`C${c + 1}`, String(c)));
  let room = null;
  try { room = await buildRoom(container, ov, markerSelect); } catch (error) {
    container.textContent = `3D view unavailable (${error.message}): see the orthographic views.`;
  }
  if (!room && !container.textContent) {
    container.textContent = "WebGL is not available in this browser: see the orthographic views.";
  }
  container.dataset.renderer = room ? "webgl" : "fallback";
  let cloud = null, cloudFrame = null, pending = 0;
  async function update() {
    const bin = Number(slider.value), frame = ov.frames[bin];
    const chosen = Number(markerSelect.value || 0), camera = Number(cameraSelect.value || 0);
    const ticket = ++pending;
    if (room) room.setFrame(bin, chosen, cloud && cloud.particles_m);
    if (figureLink) figureLink.href = `/jobs/${id}/figures/camera.png?camera=${camera}&frame=${frame}`;
    try {
      const view = await getJson(`/jobs/${id}/camera_view?camera=${camera}&frame=${frame}`);
      if (ticket === pending) drawCameraView(cameraCanvas, view, zoom && zoom.checked);
    } catch (error) { cameraCanvas.dataset.error = error.message; }
    try {
      const answer = await getJson(`/jobs/${id}/cloud?frame=${frame}`);
      if (ticket === pending && answer.frame !== cloudFrame) {
        cloud = answer; cloudFrame = answer.frame;
        if (room) room.setFrame(bin, chosen, cloud.particles_m);
      }
    } catch (error) { /* the cloud is optional */ }
  }
  slider.addEventListener("input", update);
  markerSelect.addEventListener("change", update);
  cameraSelect.addEventListener("change", update);
  if (zoom) zoom.addEventListener("change", update);
  await update();
  return room;
}
