// The viewer page: reads the job id and API key from the address, fetches the job and its
// results from the API (header X-API-Key), wires the controls to the Viewer, and shows
// progress and errors in the page.
//
// Address: /viewer/<job id>#key=<API key>. The key travels in the fragment only, which never
// reaches the server or its logs; it is kept in sessionStorage for reloads and removed from
// the address bar.

import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { Viewer } from './viewer.js';
import { drawQuality, frameAt } from './plot.js';
import { drawLandmarks } from './landmarks.js';

const API = '/v1';
const KEY_HEADER = 'X-API-Key';
const POLL_MS = 1500; // job state polling while it runs
const STAGE_MAX_SCALE = 4; // largest up-scaling of a camera image in the camera view

const $ = (id) => document.getElementById(id);

class ApiError extends Error {
  constructor(status, detail, path) {
    super(`${detail} (${status} on ${path})`);
    this.status = status;
    this.detail = detail;
    this.path = path;
  }
}

function readKey(jobId) {
  const hash = new URLSearchParams(location.hash.slice(1));
  const key = hash.get('key');
  const storeKey = `troupe-key-${jobId}`;
  if (key) {
    sessionStorage.setItem(storeKey, key);
    history.replaceState(null, '', location.pathname + location.search);
    return key;
  }
  return sessionStorage.getItem(storeKey);
}

class App {
  constructor() {
    this.jobId = decodeURIComponent(location.pathname.split('/').filter(Boolean).pop() || '');
    this.key = readKey(this.jobId);
    this.viewer = new Viewer($('view3d'));
    this.viewer.onFrame = (i) => this.onFrame(i);
    this.objectUrls = [];
    this.imageToken = 0;
    this.quality = null;
    this.calibration = null;
    this.tracks = null;
    this.view = 'orbit';
    window.troupe = this; // for the browser tests and the console
    this.bindControls();
    window.addEventListener('resize', () => this.layout());
    this.layout();
  }

  async api(path, as = 'json') {
    const response = await fetch(`${API}${path}`, { headers: this.key ? { [KEY_HEADER]: this.key } : {} });
    if (!response.ok) {
      let detail = response.statusText;
      try { detail = (await response.json()).detail || detail; } catch { /* not JSON */ }
      throw new ApiError(response.status, detail, path);
    }
    if (as === 'json') return response.json();
    if (as === 'blob') return response.blob();
    return response.arrayBuffer();
  }

  result(name, as = 'json') {
    return this.api(`/jobs/${encodeURIComponent(this.jobId)}/results/${name}`, as);
  }

  setStatus(text, state) {
    $('status').textContent = text;
    $('status').dataset.state = state;
    document.body.dataset.state = state;
  }

  showError(message) {
    $('error').textContent = message;
    $('error').hidden = false;
    this.setStatus('Error', 'error');
  }

  async start() {
    $('job-title').textContent = `job ${this.jobId}`;
    if (!this.key) {
      this.showError('No API key: open this page as /viewer/<job id>#key=<your API key>.');
      return;
    }
    try {
      await this.poll();
    } catch (err) {
      this.showError(err.message);
    }
  }

  async poll() {
    const job = await this.api(`/jobs/${encodeURIComponent(this.jobId)}`);
    if (job.state === 'queued' || job.state === 'running') {
      this.showProgress(job);
      await this.showFramesSoFar();
      setTimeout(() => this.poll().catch((err) => this.showError(err.message)), POLL_MS);
      return;
    }
    $('progress').hidden = true;
    if (job.state === 'failed') {
      this.showError(`The job failed: ${job.error || 'no reason recorded'}`);
      this.setStatus('Failed', 'failed');
      return;
    }
    if (job.state === 'cancelled') {
      this.showError('The job was cancelled: there are no results to show.');
      return;
    }
    await this.loadResults();
  }

  showProgress(job) {
    const p = job.progress;
    $('progress').hidden = false;
    const done = p ? p.frame : 0;
    const total = p ? p.n_frames : 0;
    $('progress-bar').value = total ? done / total : 0;
    const eta = p && p.eta_s != null ? `, about ${Math.round(p.eta_s)} s left` : '';
    $('progress-text').textContent = p
      ? `${job.state}: ${p.stage}, frame ${done} of ${total}${eta}`
      : `${job.state}: waiting for a worker`;
    this.setStatus(job.state === 'queued' ? 'Queued' : 'Running', job.state);
  }

  // While the job runs: the frames whose label maps are already there, and the files so far.
  async showFramesSoFar() {
    const listing = await this.api(`/jobs/${encodeURIComponent(this.jobId)}/results`);
    const perFrame = listing.data.filter((f) => /^(label_maps|labels)\//.test(f.name));
    const frames = new Set(perFrame.map((f) => f.name.split('/').pop()));
    $('progress-text').textContent += ` — ${frames.size} frame(s) with label maps so far`;
    this.fillDownloads(listing.data);
  }

  async loadResults() {
    this.setStatus('Loading results…', 'loading');
    let tracks;
    try {
      tracks = await this.result('tracks.json');
    } catch (err) {
      if (err.status === 404) throw new Error('Result missing: the job has no tracks.json.');
      throw err;
    }
    const [calibration, quality, glb, listing] = await Promise.all([
      this.result('calibration.json').catch(() => null),
      this.result('quality.json').catch(() => null),
      this.result('result.glb', 'buffer'),
      this.api(`/jobs/${encodeURIComponent(this.jobId)}/results`),
    ]);
    const gltf = await new GLTFLoader().parseAsync(glb, '');
    this.tracks = tracks;
    this.calibration = calibration;
    this.quality = quality;
    this.viewer.load(gltf, tracks);
    this.fillPersons(tracks);
    this.fillCameras(calibration);
    this.fillDownloads(listing.data);
    this.fillLegend(quality);
    $('timeline').max = String(Math.max(0, tracks.frames.length - 1));
    $('frame-count').textContent = String(tracks.frames.length);
    this.layout();
    this.onFrame(0);
    this.setStatus('Ready', 'ready');
  }

  fillPersons(tracks) {
    const box = $('persons');
    box.replaceChildren();
    for (const pid of Object.keys(tracks.persons).sort()) {
      const label = document.createElement('label');
      const input = document.createElement('input');
      input.type = 'checkbox';
      input.checked = true;
      input.dataset.person = pid;
      input.addEventListener('change', () => {
        this.viewer.setPersonVisible(pid, input.checked);
        this.updateLandmarks();
      });
      const color = this.quality?.persons?.[pid]?.color || '#ccc';
      label.append(input, swatch(color), ` person ${pid}`);
      box.append(label);
    }
  }

  fillCameras(calibration) {
    const select = $('view-select');
    for (const opt of [...select.options].slice(1)) opt.remove();
    for (const cam of calibration?.cameras || []) {
      const opt = document.createElement('option');
      opt.value = cam.name;
      opt.textContent = `${cam.name} (${cam.width}×${cam.height})`;
      select.append(opt);
    }
  }

  fillDownloads(files) {
    const list = $('downloads');
    list.replaceChildren();
    for (const f of files.filter((x) => !x.name.includes('/'))) {
      const li = document.createElement('li');
      const a = document.createElement('a');
      a.href = '#';
      a.textContent = `${f.name} (${(f.size_bytes / 1024).toFixed(0)} KiB)`;
      a.addEventListener('click', (ev) => { ev.preventDefault(); this.download(f.name); });
      li.append(a);
      list.append(li);
    }
  }

  fillLegend(quality) {
    const legend = $('plot-legend');
    legend.replaceChildren();
    if (!quality) { legend.textContent = 'No quality.json in the results.'; return; }
    for (const [pid, p] of Object.entries(quality.persons)) {
      const span = document.createElement('span');
      span.append(swatch(p.color), `${pid}: residual${p.gt_joint_error_mean_mm ? ', - - error vs truth' : ''}`);
      legend.append(span);
    }
    const g = document.createElement('span');
    g.append(swatch('#ffa630'), 'global optimisation');
    legend.append(g);
  }

  async download(name) {
    const blob = await this.result(name, 'blob').catch((err) => { this.showError(err.message); return null; });
    if (!blob) return;
    const url = URL.createObjectURL(blob);
    const a = document.createElement('a');
    a.href = url;
    a.download = name;
    a.click();
    setTimeout(() => URL.revokeObjectURL(url), 0);
  }

  bindControls() {
    $('play').addEventListener('click', () => {
      if (this.viewer.playing) { this.viewer.pause(); $('play').textContent = 'Play'; }
      else { this.viewer.play(); $('play').textContent = 'Pause'; }
    });
    $('speed').addEventListener('change', () => { this.viewer.speed = Number($('speed').value); });
    $('timeline').addEventListener('input', () => this.viewer.setFrame(Number($('timeline').value)));
    $('show-mesh').addEventListener('change', () => this.viewer.setMeshVisible($('show-mesh').checked));
    $('show-skeleton').addEventListener('change', () => this.viewer.setSkeletonVisible($('show-skeleton').checked));
    $('show-footage').addEventListener('change', () => this.updateImages());
    $('show-labels').addEventListener('change', () => this.updateImages());
    $('show-landmarks').addEventListener('change', () => this.updateLandmarks());
    $('view-select').addEventListener('change', () => this.setView($('view-select').value));
    $('plot').addEventListener('click', (ev) => {
      if (this.quality) this.viewer.setFrame(frameAt($('plot'), this.quality, ev.clientX));
    });
  }

  setView(name) {
    this.view = name;
    if (name === 'orbit') this.viewer.useOrbit();
    this.layout();
    if (name !== 'orbit') this.viewer.useCalibratedCamera(this.cameraByName(name));
    this.updateImages();
  }

  cameraByName(name) {
    return (this.calibration?.cameras || []).find((c) => c.name === name);
  }

  // Stage size: the whole area in orbit view; the camera's aspect (integer-free scale up to
  // STAGE_MAX_SCALE) in a camera view, so that stage pixels map linearly to image pixels.
  layout() {
    const area = $('stage-area').getBoundingClientRect();
    let w = Math.max(1, Math.floor(area.width));
    let h = Math.max(1, Math.floor(area.height));
    const cam = this.view !== 'orbit' ? this.cameraByName(this.view) : null;
    if (cam) {
      const scale = Math.min(STAGE_MAX_SCALE, w / cam.width, h / cam.height);
      w = Math.round(cam.width * scale);
      h = Math.round(cam.height * scale);
    }
    const stage = $('stage');
    stage.style.width = `${w}px`;
    stage.style.height = `${h}px`;
    this.viewer.resize(w, h);
    if (cam) this.viewer.useCalibratedCamera(cam);
    $('landmarks').width = w;
    $('landmarks').height = h;
    this.updateLandmarks();
  }

  onFrame(i) {
    $('timeline').value = String(i);
    $('frame-number').textContent = String(this.tracks ? this.tracks.frames[i].index : i);
    document.body.dataset.frame = String(i);
    drawQuality($('plot'), this.quality, i);
    if (this.view !== 'orbit') this.updateImages();
    this.updateLandmarks();
  }

  // The learned landmarks of the current frame over the camera view (tracks.json's
  // landmarks_px; only views where the learned stage ran have them).
  updateLandmarks() {
    const canvas = $('landmarks');
    const cam = this.view !== 'orbit' && this.tracks ? this.cameraByName(this.view) : null;
    canvas.hidden = !(cam && $('show-landmarks').checked);
    const frame = cam && !canvas.hidden ? this.tracks.frames[this.viewer.frameIndex] : null;
    const shown = (pid) => document.querySelector(`#persons input[data-person="${pid}"]`)?.checked !== false;
    const colorOf = (pid) => this.quality?.persons?.[pid]?.color || '#ffffff';
    document.body.dataset.landmarks = String(drawLandmarks(canvas, frame, cam, colorOf, shown));
  }

  // Footage and label map of the current frame in the camera view (fetched with the key,
  // shown through object URLs that are revoked when replaced).
  async updateImages() {
    const footage = $('footage'), labels = $('labels');
    const inCamera = this.view !== 'orbit' && this.tracks;
    footage.hidden = !(inCamera && $('show-footage').checked);
    labels.hidden = !(inCamera && $('show-labels').checked);
    if (!inCamera) return;
    const token = ++this.imageToken;
    const frame = this.tracks.frames[this.viewer.frameIndex].frame;
    const load = async (img, name, wanted) => {
      if (!wanted) return;
      const blob = await this.result(name, 'blob').catch(() => null);
      if (token !== this.imageToken) return;
      if (!blob) { img.removeAttribute('src'); return; }
      const url = URL.createObjectURL(blob);
      this.objectUrls.push(url);
      img.src = url;
      await img.decode().catch(() => {});
    };
    await Promise.all([
      load(footage, `frames/${this.view}/${frame}.jpg`, !footage.hidden),
      load(labels, `label_maps/${this.view}/${frame}.png`, !labels.hidden),
    ]);
    if (token === this.imageToken) {
      const keep = [footage.src, labels.src];
      for (const url of this.objectUrls.filter((u) => !keep.includes(u))) URL.revokeObjectURL(url);
      this.objectUrls = this.objectUrls.filter((u) => keep.includes(u));
      document.body.dataset.images = `${this.view}/${frame}`;
    }
  }
}

function swatch(color) {
  const s = document.createElement('span');
  s.className = 'swatch';
  s.style.background = color;
  return s;
}

new App().start();
