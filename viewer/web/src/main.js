// The seafloor dive viewer: the model's 3D Tiles (levels of detail paged by distance), the map layers draped on the
// bathymetry, the tracks, picking, measuring and a shareable view. Everything it reads is named, relative to this
// page, by manifest.json (viewer/build.py writes it), so the page works from any static copy of the products folder.
//
// The scene is the dive's local east-north-up frame (x east, y north, z up, metres from the dive origin): the
// tileset's root transform (ENU -> ECEF) is undone on the tiles' group, and the manifest's NED values map to it as
// (east, north, -depth).

import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { TilesRenderer } from '3d-tiles-renderer';
import proj4 from 'proj4';

const $ = (id) => document.getElementById(id);
const world = (n, e, d) => new THREE.Vector3(e, n, -d);

let manifest, renderer, scene, camera, controls, tiles, surface, canvas;
let toLatLon, toProjected;
const layerMaterials = {};
const trackObjects = {};
const requested = [];
let dirty = true;
let mode = 'pick';
const measurePoints = [];
let measureObject = null;
let pickMarker = null;
let lastPick = null;
let shaded = false;

function requestRender() { dirty = true; }

function fmt(v, digits) { return Number.isFinite(v) ? v.toFixed(digits) : '–'; }

async function loadManifest() {
  const r = await fetch('manifest.json');
  if (!r.ok) throw new Error(`manifest.json: HTTP ${r.status}`);
  return r.json();
}

function setupProjections(frame) {
  toLatLon = (n, e) => { const [lon, lat] = proj4(frame.proj4, 'WGS84', [e, n]); return [lat, lon]; };
  toProjected = frame.crs_proj4 ? (n, e) => proj4(frame.proj4, frame.crs_proj4, [e, n]) : null;
}

function vertexMaterial(old) {
  const opts = { vertexColors: true, side: THREE.DoubleSide };
  const m = shaded ? new THREE.MeshLambertMaterial(opts) : new THREE.MeshBasicMaterial(opts);
  if (old && old.map) { m.map = old.map; m.vertexColors = false; }
  return m;
}

function styleTile(sceneObj) {
  sceneObj.traverse((c) => {
    if (!c.isMesh) return;
    if (shaded && !c.geometry.attributes.normal) c.geometry.computeVertexNormals();
    const old = c.material;
    c.material = vertexMaterial(old);
    old.dispose();
  });
}

function restyleModel() {
  tiles.forEachLoadedModel(styleTile);
  requestRender();
}

function setupTiles() {
  tiles = new TilesRenderer(manifest.tileset);
  // Coarser levels' vertex colours are averaged: refine a little sooner than the 16 px default
  tiles.errorTarget = manifest.error_target_px ?? 2;
  tiles.setCamera(camera);
  tiles.setResolutionFromRenderer(camera, renderer);
  tiles.group.visible = false;
  tiles.addEventListener('load-root-tileset', (e) => {
    const t = e.tileset.root.transform;
    if (t) {
      const inv = new THREE.Matrix4().fromArray(t).invert();
      inv.decompose(tiles.group.position, tiles.group.quaternion, tiles.group.scale);
      tiles.group.updateMatrixWorld(true);
    }
    tiles.group.visible = true;
    requestRender();
  });
  tiles.addEventListener('tile-download-start', (e) => { requested.push(e.url); });
  tiles.addEventListener('load-model', (e) => { styleTile(e.scene); requestRender(); });
  tiles.addEventListener('needs-update', requestRender);
  tiles.addEventListener('tiles-load-end', requestRender);
  tiles.addEventListener('load-error', (e) => {
    if (!e.tile) {  // the tileset itself: there is no model to show
      console.error(`tileset failed to load: ${e.url}: ${e.error}`);
      $('status').textContent = `The model's tileset (${e.url}) did not load: ${e.error}`;
      return;
    }
    // a missing tile is reported, not thrown: the rest of the model still pages
    console.warn(`tile failed to load: ${e.url}: ${e.error}`);
  });
  scene.add(tiles.group);
}

function setupSurface() {
  // The layers are draped on a height field sampled from the bathymetry (or flat at the model's mean depth)
  const s = manifest.surface;
  if (!s) return;
  const [n0, e0, n1, e1] = s.bounds_ne;
  const rows = s.rows, cols = s.cols;
  const pos = new Float32Array(rows * cols * 3);
  const uv = new Float32Array(rows * cols * 2);
  const fill = s.fill_depth_m;
  for (let r = 0; r < rows; r++) {
    for (let c = 0; c < cols; c++) {
      const k = r * cols + c;
      const n = n1 - (n1 - n0) * (r / (rows - 1));
      const e = e0 + (e1 - e0) * (c / (cols - 1));
      const d = s.depth_m[k] ?? fill;
      pos.set([e, n, -d + s.lift_m], 3 * k);
      uv.set([c / (cols - 1), 1 - r / (rows - 1)], 2 * k);
    }
  }
  const index = [];
  for (let r = 0; r < rows - 1; r++) {
    for (let c = 0; c < cols - 1; c++) {
      const a = r * cols + c, b = a + 1, d = a + cols, e = d + 1;
      index.push(a, d, b, b, d, e);
    }
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  g.setAttribute('uv', new THREE.BufferAttribute(uv, 2));
  g.setIndex(index);
  surface = new THREE.Mesh(g, new THREE.MeshBasicMaterial({ visible: false }));
  surface.visible = false;
  scene.add(surface);
  const loader = new THREE.TextureLoader();
  for (const layer of manifest.layers) {
    const tex = loader.load(layer.image, requestRender);
    tex.colorSpace = THREE.NoColorSpace;
    tex.magFilter = layer.nearest ? THREE.NearestFilter : THREE.LinearFilter;
    tex.minFilter = layer.nearest ? THREE.NearestFilter : THREE.LinearMipmapLinearFilter;
    layerMaterials[layer.name] = new THREE.MeshBasicMaterial({
      map: tex, transparent: true, opacity: 1.0, alphaTest: 0.5, side: THREE.DoubleSide,
      polygonOffset: true, polygonOffsetFactor: -2, polygonOffsetUnits: -2,
    });
  }
}

function showLayer(name) {
  if (!surface) return;
  if (!name || !layerMaterials[name]) { surface.visible = false; requestRender(); return; }
  surface.material = layerMaterials[name];
  surface.material.opacity = Number($('opacity').value);
  surface.visible = true;
  const layer = manifest.layers.find((l) => l.name === name);
  $('legend').innerHTML = layer && layer.legend ? legendHtml(layer.legend) : '';
  requestRender();
}

function legendHtml(legend) {
  if (legend.classes) {
    return legend.classes.map((c) => `<div><span class="swatch" style="background:${c.colour}"></span>${c.name}</div>`)
      .join('');
  }
  if (legend.ramp) {
    const stops = legend.ramp.map((c, i) => `${c} ${(100 * i / (legend.ramp.length - 1)).toFixed(0)}%`).join(',');
    return `<div>${legend.title}</div><div class="ramp" style="background:linear-gradient(to right,${stops})"></div>`
      + `<div class="ramp-labels"><span>${legend.min.toFixed(2)}</span><span>${legend.max.toFixed(2)} ${legend.unit}</span></div>`;
  }
  return '';
}

function setupTracks() {
  for (const t of manifest.tracks) {
    const pts = t.ned.map(([n, e, d]) => world(n, e, d));
    const g = new THREE.BufferGeometry().setFromPoints(pts);
    const line = new THREE.Line(g, new THREE.LineBasicMaterial({ color: t.colour, depthTest: false, transparent: true }));
    line.renderOrder = 10;
    line.visible = t.visible !== false;
    trackObjects[t.name] = line;
    scene.add(line);
  }
}

function buildUi() {
  const layerSel = $('layer');
  for (const l of manifest.layers) {
    const o = document.createElement('option');
    o.value = l.name; o.textContent = l.title;
    layerSel.appendChild(o);
  }
  layerSel.addEventListener('change', () => { showLayer(layerSel.value); saveView(); });
  $('opacity').addEventListener('input', () => { if (surface) surface.material.opacity = Number($('opacity').value); requestRender(); });
  $('model').addEventListener('change', () => { tiles.group.visible = $('model').checked; requestRender(); saveView(); });
  $('shaded').addEventListener('change', () => { shaded = $('shaded').checked; restyleModel(); });
  const tracksDiv = $('tracks');
  for (const t of manifest.tracks) {
    const label = document.createElement('label');
    label.innerHTML = `<input type="checkbox" ${t.visible !== false ? 'checked' : ''}> `
      + `<span class="swatch" style="background:${t.colour}"></span>${t.title}`;
    label.querySelector('input').addEventListener('change', (ev) => {
      trackObjects[t.name].visible = ev.target.checked; requestRender();
    });
    tracksDiv.appendChild(label);
  }
  for (const m of ['pick', 'distance', 'area']) {
    $(`mode-${m}`).addEventListener('click', () => setMode(m));
  }
  $('clear').addEventListener('click', clearMeasure);
  $('home').addEventListener('click', () => { homeView(); saveView(); });
  $('title').textContent = manifest.name || 'seafloor dive';
}

function setMode(m) {
  mode = m;
  for (const k of ['pick', 'distance', 'area']) $(`mode-${k}`).classList.toggle('active', k === m);
  clearMeasure();
}

function clearMeasure() {
  measurePoints.length = 0;
  if (measureObject) { scene.remove(measureObject); measureObject = null; }
  $('measure').textContent = mode === 'pick' ? '' : (mode === 'distance' ? 'Click points along the line.' : 'Click the corners of the area.');
  requestRender();
}

// --- picking ---

const raycaster = new THREE.Raycaster();
raycaster.firstHitOnly = true;

function ndc(x, y) {
  const r = canvas.getBoundingClientRect();
  return new THREE.Vector2(((x - r.left) / r.width) * 2 - 1, -((y - r.top) / r.height) * 2 + 1);
}

function hitAt(x, y) {
  raycaster.setFromCamera(ndc(x, y), camera);
  const targets = [];
  if (tiles.group.visible) targets.push(tiles.group);
  if (surface && surface.visible) targets.push(surface);
  const hits = raycaster.intersectObjects(targets, true);
  return hits.length ? hits[0].point.clone() : null;
}

function pointInPolygon(n, e, poly) {
  let inside = false;
  for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
    const [ni, ei] = poly[i], [nj, ej] = poly[j];
    if ((ei > e) !== (ej > e) && n < ((nj - ni) * (e - ei)) / (ej - ei) + ni) inside = !inside;
  }
  return inside;
}

function describe(p) {
  const north = p.y, east = p.x, depth = -p.z;
  const [lat, lon] = toLatLon(north, east);
  const out = { north_m: north, east_m: east, depth_m: depth, lat_deg: lat, lon_deg: lon };
  if (toProjected) {
    const [x, y] = toProjected(north, east);
    out.projected = { easting_m: x, northing_m: y, crs: manifest.frame.crs_name };
  }
  out.images = manifest.pairs.filter((q) => q.footprint_ne.length > 2 && pointInPolygon(north, east, q.footprint_ne))
    .map((q) => ({ stem: q.stem, image: q.image, time_utc: q.time_utc, thumbnail: q.thumbnail || null }));
  return out;
}

function pick(x, y) {
  const p = hitAt(x, y);
  if (!p) return null;
  lastPick = describe(p);
  showPick(p, lastPick);
  return lastPick;
}

function showPick(p, d) {
  if (!pickMarker) {
    pickMarker = new THREE.Mesh(new THREE.SphereGeometry(1, 12, 8),
      new THREE.MeshBasicMaterial({ color: 0xff2060, depthTest: false, transparent: true }));
    pickMarker.renderOrder = 20;
    scene.add(pickMarker);
  }
  pickMarker.position.copy(p);
  pickMarker.scale.setScalar(pixelSize() * 5);
  const rows = [
    ['Latitude, longitude', `${fmt(d.lat_deg, 8)}°, ${fmt(d.lon_deg, 8)}°`],
  ];
  if (d.projected) rows.push([d.projected.crs, `E ${fmt(d.projected.easting_m, 3)} m, N ${fmt(d.projected.northing_m, 3)} m`]);
  rows.push(['From the dive origin', `N ${fmt(d.north_m, 3)} m, E ${fmt(d.east_m, 3)} m`]);
  rows.push(['Depth', `${fmt(d.depth_m, 3)} m`]);
  const imgs = d.images.length
    ? d.images.map((i) => (i.thumbnail
      ? `<figure><a href="${i.thumbnail}" target="_blank"><img src="${i.thumbnail}" alt="${i.image}" title="${i.image} ${i.time_utc}"></a><figcaption>${i.time_utc.slice(11)}</figcaption></figure>`
      : `<div>${i.image} <small>${i.time_utc}</small></div>`)).join('')
    : '<div>none of the pairs\' footprints holds this point</div>';
  $('pick').innerHTML = `<table>${rows.map(([k, v]) => `<tr><th>${k}</th><td>${v}</td></tr>`).join('')}</table>`
    + `<div class="seen">Seen by ${d.images.length} image${d.images.length === 1 ? '' : 's'}:</div><div class="images">${imgs}</div>`;
  requestRender();
}

function addMeasurePoint(x, y) {
  const p = hitAt(x, y);
  if (!p) return;
  measurePoints.push(p);
  if (measureObject) scene.remove(measureObject);
  const pts = mode === 'area' && measurePoints.length > 2 ? [...measurePoints, measurePoints[0]] : measurePoints;
  measureObject = new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts),
    new THREE.LineBasicMaterial({ color: 0xffff00, depthTest: false, transparent: true }));
  measureObject.renderOrder = 15;
  scene.add(measureObject);
  $('measure').textContent = measureText();
  requestRender();
}

function measureText() {
  const m = measure();
  if (mode === 'distance') {
    return `${measurePoints.length} points: ${fmt(m.length_m, 3)} m along the surface points `
      + `(${fmt(m.horizontal_m, 3)} m horizontally)`;
  }
  return `${measurePoints.length} corners: area ${fmt(m.area_m2, 3)} m² (horizontal projection), `
    + `perimeter ${fmt(m.perimeter_m, 3)} m`;
}

function measure() {
  let length = 0, horizontal = 0;
  for (let i = 1; i < measurePoints.length; i++) {
    length += measurePoints[i].distanceTo(measurePoints[i - 1]);
    horizontal += Math.hypot(measurePoints[i].x - measurePoints[i - 1].x, measurePoints[i].y - measurePoints[i - 1].y);
  }
  let area = 0, perimeter = length;
  if (measurePoints.length > 2) {
    for (let i = 0; i < measurePoints.length; i++) {
      const a = measurePoints[i], b = measurePoints[(i + 1) % measurePoints.length];
      area += a.x * b.y - b.x * a.y;
    }
    perimeter += measurePoints[measurePoints.length - 1].distanceTo(measurePoints[0]);
  }
  return { length_m: length, horizontal_m: horizontal, area_m2: Math.abs(area) / 2, perimeter_m: perimeter,
    points_ned: measurePoints.map((p) => [p.y, p.x, -p.z]) };
}

// --- view: home, URL hash, scale bar and north arrow ---

function homeView() {
  const [n0, e0, n1, e1] = manifest.bounds_ne;
  const d = manifest.depth_m ?? 0;
  const target = world((n0 + n1) / 2, (e0 + e1) / 2, d);
  // fit the survey into the part of the canvas right of the panel (all of it when the panel is hidden)
  const panel = $('panel');
  const covered = panel && panel.offsetParent !== null ? panel.offsetLeft + panel.offsetWidth : 0;
  const width = Math.max(canvas.clientWidth - covered, canvas.clientWidth / 2);
  const half = Math.max((n1 - n0) / 2, (e1 - e0) / 2 * canvas.clientHeight / width);
  const tan = Math.tan(THREE.MathUtils.degToRad(camera.fov / 2));
  const h = 1.1 * half / tan;
  const mpp = 2 * h * tan / canvas.clientHeight;
  target.x -= (canvas.clientWidth - width) / 2 * mpp;
  // a hair south of straight above, so that north is up on the screen
  setView([target.x, target.y - 1e-3 * h, target.z + h], target.toArray());
}

function setView(position, target) {
  camera.position.fromArray(position);
  controls.target.fromArray(target);
  controls.update();
  requestRender();
}

function saveView() {
  const r = (v) => v.toArray().map((x) => x.toFixed(3)).join(',');
  const parts = [`camera=${r(camera.position)}`, `target=${r(controls.target)}`];
  const layer = $('layer').value;
  if (layer) parts.push(`layer=${layer}`);
  if (!$('model').checked) parts.push('model=0');
  history.replaceState(null, '', `#${parts.join('&')}`);
}

function restoreView() {
  const h = new URLSearchParams(location.hash.slice(1));
  const cam = (h.get('camera') || '').split(',').map(Number);
  const tgt = (h.get('target') || '').split(',').map(Number);
  if (h.get('layer') && manifest.layers.some((l) => l.name === h.get('layer'))) {
    $('layer').value = h.get('layer'); showLayer(h.get('layer'));
  }
  if (h.get('model') === '0') { $('model').checked = false; tiles.group.visible = false; }
  if (cam.length === 3 && tgt.length === 3 && [...cam, ...tgt].every(Number.isFinite)) {
    setView(cam, tgt);
    return true;
  }
  return false;
}

function pixelSize() {
  // metres per CSS pixel at the orbit target's distance
  const dist = camera.position.distanceTo(controls.target);
  return 2 * dist * Math.tan(THREE.MathUtils.degToRad(camera.fov / 2)) / canvas.clientHeight;
}

function updateOverlays() {
  const mpp = pixelSize();
  const raw = 120 * mpp;
  const p = 10 ** Math.floor(Math.log10(raw));
  const nice = [5, 2, 1].map((k) => k * p).find((v) => v <= raw) || p;
  $('scalebar').style.width = `${nice / mpp}px`;
  $('scalelabel').textContent = nice >= 1 ? `${nice} m` : `${Math.round(nice * 1000) / 10} cm`;
  const a = controls.target.clone().project(camera);
  const b = controls.target.clone().add(new THREE.Vector3(0, 1, 0)).project(camera);
  const angle = Math.atan2(b.x - a.x, (b.y - a.y) / camera.aspect);
  $('north').style.transform = `rotate(${-angle}rad)`;
  if (pickMarker) pickMarker.scale.setScalar(mpp * 5);
}

function project(n, e, d) {
  const v = world(n, e, d).project(camera);
  const r = canvas.getBoundingClientRect();
  return { x: r.left + (v.x + 1) / 2 * r.width, y: r.top + (1 - v.y) / 2 * r.height };
}

// --- main ---

function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  if (tiles) tiles.setResolutionFromRenderer(camera, renderer);
  requestRender();
}

function loop() {
  requestAnimationFrame(loop);
  if (!dirty) return;
  dirty = false;
  controls.update();
  camera.updateMatrixWorld();
  tiles.update();
  renderer.render(scene, camera);
  updateOverlays();
  const s = tiles.stats || {};
  // keep going while tiles are queued, downloading or parsing: each update starts the next ones
  if ((s.queued || 0) + (s.downloading || 0) + (s.parsing || 0) > 0 || tiles.loadProgress < 1) dirty = true;
}

function idle() {
  // resolves once no tile is queued, downloading or parsing and a frame has been drawn after that
  return new Promise((resolve) => {
    let quiet = 0;
    const check = () => {
      const s = tiles.stats || {};
      const busy = (s.queued || 0) + (s.downloading || 0) + (s.parsing || 0) > 0 || tiles.loadProgress < 1
        || !tiles.root || dirty;
      quiet = busy ? 0 : quiet + 1;
      if (quiet >= 3) resolve(); else setTimeout(check, 50);
    };
    requestRender();
    check();
  });
}

async function main() {
  canvas = $('canvas');
  renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio);
  // colours as stored: vertex colours and layer images are shown unconverted (sRGB values in, sRGB out)
  renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
  renderer.setClearColor(0x0b1d2a);
  scene = new THREE.Scene();
  camera = new THREE.PerspectiveCamera(45, 1, 0.01, 10000);
  camera.up.set(0, 0, 1);
  controls = new OrbitControls(camera, canvas);
  controls.screenSpacePanning = true;
  controls.addEventListener('change', requestRender);
  controls.addEventListener('end', saveView);
  // for the shaded relief only (the default shows the colours unlit): light from above, a little from the north-west
  scene.add(new THREE.AmbientLight(0xffffff, 0.9));
  const sun = new THREE.DirectionalLight(0xffffff, 2.4);
  sun.position.set(-0.4, 0.5, 1.0);
  scene.add(sun);

  manifest = await loadManifest();
  camera.near = manifest.near_m ?? 0.01;
  setupProjections(manifest.frame);
  setupTiles();
  setupSurface();
  setupTracks();
  buildUi();
  window.addEventListener('resize', resize);
  resize();
  if (!restoreView()) homeView();
  setMode('pick');

  let down = null;
  canvas.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
  canvas.addEventListener('pointerup', (e) => {
    if (!down || Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4) return;
    if (mode === 'pick') pick(e.clientX, e.clientY); else addMeasurePoint(e.clientX, e.clientY);
  });
  window.addEventListener('hashchange', () => { restoreView(); });
  loop();
}

const ready = main();
ready.catch((e) => { console.error(`viewer: ${e.message || e}`); const s = $('status'); if (s) s.textContent = `${e}`; });

window.seafloorViewer = {
  ready,
  idle,
  pick,
  project,
  setView: (position, target) => { setView(position, target); saveView(); },
  homeView: () => { homeView(); saveView(); },
  setMode,
  addMeasurePoint,
  measure,
  showLayer: (name) => { $('layer').value = name || ''; showLayer(name); saveView(); },
  setTrackVisible: (name, visible) => { if (trackObjects[name]) { trackObjects[name].visible = visible; requestRender(); } },
  // the content of the tiles drawn now (their file names)
  visibleTiles: () => [...tiles.visibleTiles].map((t) => t.content && t.content.uri).filter(Boolean)
    .map((u) => u.split('/').pop()),
  get lastPick() { return lastPick; },
  get requested() { return [...requested]; },
  // the camera's view and projection matrices (column-major) and the canvas's place on the page: world (east, north,
  // up) -> CSS pixels, for checking a rendering against the maps
  cameraMatrices: () => {
    camera.updateMatrixWorld();
    const r = canvas.getBoundingClientRect();
    return { view: camera.matrixWorldInverse.toArray(), projection: camera.projectionMatrix.toArray(),
      rect: [r.left, r.top, r.width, r.height] };
  },
  get camera() { return { position: camera.position.toArray(), target: controls.target.toArray(), fov: camera.fov }; },
};
