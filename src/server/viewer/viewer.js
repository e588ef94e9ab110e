// hybridpf viewer: open or drop a cloud, the server filters it, the page
// draws input and output with WebGL2, coloured by how far each point moved.
//
// The server decodes every format (POST /v1/points answers float32 x, y, z
// relative to an origin), so the page carries no file decoders of its own
// and shows exactly what the service read.
'use strict';

(() => {
  /** Clouds with more points than this go through the jobs API (no request
   *  deadline, progress shown) where the server has it. */
  const JOB_POINTS = 1_000_000;
  const BACKGROUND = [0.106, 0.114, 0.133];
  /** Points per cloud drawn while the view moves; all of them once it rests.
   *  Points are stored in a shuffled order, so the first ones are an even
   *  sample of the whole cloud. */
  const MOVING_POINTS = 250_000;

  /** Matplotlib's viridis sampled at nine points: the map `hybridpf render`
   *  uses, so pictures and the page agree. */
  const VIRIDIS = [
    [68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
    [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37],
  ];

  const $ = (id) => document.getElementById(id);

  function colourAt(t) {
    const f = Math.min(Math.max(t, 0), 1) * (VIRIDIS.length - 1);
    const i = Math.min(Math.floor(f), VIRIDIS.length - 2);
    const w = f - i;
    return [0, 1, 2].map((k) => Math.round(VIRIDIS[i][k] * (1 - w) + VIRIDIS[i + 1][k] * w));
  }

  /** Three significant digits, exponent beyond 1e±4 (as `hybridpf render`). */
  function formatValue(v) {
    if (v === 0) return '0';
    const a = Math.abs(v);
    if (a >= 1e4 || a < 1e-3) return v.toExponential(2);
    return v.toFixed(Math.max(0, 2 - Math.floor(Math.log10(a))));
  }

  function formatSeconds(s) {
    if (!Number.isFinite(s)) return '–';
    return s < 1 ? `${(s * 1000).toFixed(0)} ms` : `${s.toFixed(2)} s`;
  }

  // ---------------------------------------------------------------- maths

  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2);
    const nf = 1 / (near - far);
    return new Float32Array([
      f / aspect, 0, 0, 0,
      0, f, 0, 0,
      0, 0, (far + near) * nf, -1,
      0, 0, 2 * far * near * nf, 0,
    ]);
  }

  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const normalise = (a) => {
    const l = Math.hypot(a[0], a[1], a[2]) || 1;
    return [a[0] / l, a[1] / l, a[2] / l];
  };
  /** Turns a cloud's up axis to z (column-major, as GL takes it). */
  const UP = {
    z: { axis: 2, model: new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]) },
    y: { axis: 1, model: new Float32Array([1, 0, 0, 0, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1]) },
    x: { axis: 0, model: new Float32Array([0, 0, 1, 0, 0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 0, 1]) },
  };

  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

  function lookAt(eye, target, up) {
    const z = normalise(sub(eye, target));
    const x = normalise(cross(up, z));
    const y = cross(z, x);
    return new Float32Array([
      x[0], y[0], z[0], 0,
      x[1], y[1], z[1], 0,
      x[2], y[2], z[2], 0,
      -dot(x, eye), -dot(y, eye), -dot(z, eye), 1,
    ]);
  }

  function multiply(a, b) {
    const out = new Float32Array(16);
    for (let c = 0; c < 4; c++) {
      for (let r = 0; r < 4; r++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        out[c * 4 + r] = s;
      }
    }
    return out;
  }

  // ------------------------------------------------------------- renderer

  const VERTEX = `#version 300 es
    in vec3 a_position;
    in vec4 a_colour;
    uniform mat4 u_mvp;
    uniform float u_size;
    out vec3 v_colour;
    void main() {
      gl_Position = u_mvp * vec4(a_position, 1.0);
      gl_PointSize = u_size;
      v_colour = a_colour.rgb;
    }`;

  const FRAGMENT = `#version 300 es
    precision mediump float;
    in vec3 v_colour;
    uniform float u_round;
    out vec4 colour;
    void main() {
      vec2 c = gl_PointCoord * 2.0 - 1.0;
      float r = dot(c, c);
      if (u_round > 0.5 && r > 1.0) discard;
      // A little shading so that round points read as dots, not a flat sheet.
      colour = vec4(v_colour * (1.0 - 0.25 * r * u_round), 1.0);
    }`;

  class Renderer {
    constructor(canvas) {
      this.canvas = canvas;
      const gl = canvas.getContext('webgl2', { antialias: false, alpha: false });
      if (!gl) throw new Error('This browser has no WebGL2, which the viewer needs.');
      this.gl = gl;
      this.program = this.link(VERTEX, FRAGMENT);
      this.loc = {
        position: gl.getAttribLocation(this.program, 'a_position'),
        colour: gl.getAttribLocation(this.program, 'a_colour'),
        mvp: gl.getUniformLocation(this.program, 'u_mvp'),
        size: gl.getUniformLocation(this.program, 'u_size'),
        round: gl.getUniformLocation(this.program, 'u_round'),
      };
      // Colours are worked out per point when the cloud or the colouring
      // changes, not per frame: software renderers draw much faster so.
      this.lut = new Uint8Array(256 * 3);
      for (let i = 0; i < 256; i++) this.lut.set(colourAt(i / 255), 3 * i);
      this.clouds = { input: null, output: null };
      this.mode = 'split';
      this.split = 0.5;
      this.pointSize = 2;
      this.colour = 'displacement';
      this.displacementRange = [0, 1];
      this.heightRange = [0, 1];
      this.bounds = null;
      this.up = 'z';
      this.radius = 1;
      this.resetCamera();
      this.pending = false;
      this.moving = false;
      this.restTimer = 0;
    }

    /** The view is moving: draw the sample until it rests for a moment. */
    moved() {
      this.moving = true;
      clearTimeout(this.restTimer);
      this.restTimer = setTimeout(() => {
        this.moving = false;
        this.request();
      }, 200);
    }

    link(vs, fs) {
      const gl = this.gl;
      const compile = (type, src) => {
        const s = gl.createShader(type);
        gl.shaderSource(s, src);
        gl.compileShader(s);
        if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
        return s;
      };
      const p = gl.createProgram();
      gl.attachShader(p, compile(gl.VERTEX_SHADER, vs));
      gl.attachShader(p, compile(gl.FRAGMENT_SHADER, fs));
      gl.linkProgram(p);
      if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
      return p;
    }

    /** Uploads one cloud: positions (x, y, z per point) and one value per point. */
    upload(which, positions, values) {
      const gl = this.gl;
      this.release(which);
      const vao = gl.createVertexArray();
      gl.bindVertexArray(vao);
      const pos = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, pos);
      gl.bufferData(gl.ARRAY_BUFFER, positions, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(this.loc.position);
      gl.vertexAttribPointer(this.loc.position, 3, gl.FLOAT, false, 0, 0);
      const colours = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, colours);
      gl.enableVertexAttribArray(this.loc.colour);
      gl.vertexAttribPointer(this.loc.colour, 4, gl.UNSIGNED_BYTE, true, 0, 0);
      gl.bindVertexArray(null);
      this.clouds[which] = { vao, buffers: [pos, colours], count: positions.length / 3, positions, values };
      this.recolour(which);
    }

    /** Each point's colour under the current colouring. */
    recolour(which) {
      const cloud = this.clouds[which];
      if (!cloud) return;
      const n = cloud.count;
      const rgba = new Uint8Array(4 * n);
      const byHeight = this.colour === 'height';
      const axis = UP[this.up].axis;
      const [lo, hi] = byHeight ? this.heightRange : this.displacementRange;
      const scale = 255 / Math.max(hi - lo, 1e-30);
      const flat = this.colour === 'flat';
      for (let i = 0; i < n; i++) {
        if (flat) {
          rgba.set([209, 214, 224, 255], 4 * i);
          continue;
        }
        const v = byHeight ? cloud.positions[3 * i + axis] : cloud.values[i];
        const c = Math.min(255, Math.max(0, Math.round((v - lo) * scale))) || 0;
        rgba[4 * i] = this.lut[3 * c];
        rgba[4 * i + 1] = this.lut[3 * c + 1];
        rgba[4 * i + 2] = this.lut[3 * c + 2];
        rgba[4 * i + 3] = 255;
      }
      const gl = this.gl;
      gl.bindBuffer(gl.ARRAY_BUFFER, cloud.buffers[1]);
      gl.bufferData(gl.ARRAY_BUFFER, rgba, gl.STATIC_DRAW);
      this.request();
    }

    setColouring(colour) {
      this.colour = colour;
      this.recolour('input');
      this.recolour('output');
    }

    release(which) {
      const c = this.clouds[which];
      if (!c) return;
      this.gl.deleteVertexArray(c.vao);
      c.buffers.forEach((b) => this.gl.deleteBuffer(b));
      this.clouds[which] = null;
    }

    /** Frames a cloud of these bounds (its positions are relative to the
     *  centre of its box). */
    frame(bounds) {
      const { lo, hi } = bounds;
      const radius = 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
      this.radius = radius > 0 && Number.isFinite(radius) ? radius : 1;
      this.bounds = bounds;
      this.setUp(this.up);
      this.resetCamera();
    }

    setUp(up) {
      this.up = up;
      const axis = UP[up].axis;
      if (this.bounds) this.heightRange = [this.bounds.lo[axis], this.bounds.hi[axis]];
      if (this.colour === 'height') {
        this.recolour('input');
        this.recolour('output');
      }
      this.request();
    }

    resetCamera() {
      this.camera = { yaw: -Math.PI / 3, pitch: 0.45, distance: 2.2 * this.radius, target: [0, 0, 0] };
      this.request();
    }

    eye() {
      const { yaw, pitch, distance, target } = this.camera;
      return [
        target[0] + distance * Math.cos(pitch) * Math.cos(yaw),
        target[1] + distance * Math.cos(pitch) * Math.sin(yaw),
        target[2] + distance * Math.sin(pitch),
      ];
    }

    orbit(dx, dy) {
      this.camera.yaw -= dx * 0.008;
      this.camera.pitch = Math.min(1.55, Math.max(-1.55, this.camera.pitch + dy * 0.008));
      this.moved();
      this.request();
    }

    pan(dx, dy) {
      const eye = this.eye();
      const forward = normalise(sub(this.camera.target, eye));
      const right = normalise(cross(forward, [0, 0, 1]));
      const up = cross(right, forward);
      const k = (this.camera.distance * 0.8) / Math.max(this.canvas.clientHeight, 1);
      for (let i = 0; i < 3; i++) this.camera.target[i] += (-dx * right[i] + dy * up[i]) * k;
      this.moved();
      this.request();
    }

    zoom(steps) {
      this.camera.distance = Math.min(
        100 * this.radius,
        Math.max(0.01 * this.radius, this.camera.distance * Math.exp(steps * 0.0015)),
      );
      this.moved();
      this.request();
    }

    matrix(aspect) {
      const d = this.camera.distance;
      const near = Math.max(d - 4 * this.radius, d * 0.01, 1e-6);
      const far = d + 4 * this.radius;
      const view = lookAt(this.eye(), this.camera.target, [0, 0, 1]);
      return multiply(perspective(Math.PI / 4, aspect, near, far), multiply(view, UP[this.up].model));
    }

    /** Draws at the next animation frame (many requests, one frame). */
    request() {
      if (this.pending) return;
      this.pending = true;
      requestAnimationFrame(() => {
        this.pending = false;
        this.draw();
      });
    }

    resize() {
      const dpr = window.devicePixelRatio || 1;
      const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
      const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
      if (this.canvas.width !== w || this.canvas.height !== h) {
        this.canvas.width = w;
        this.canvas.height = h;
      }
      return [w, h];
    }

    draw() {
      const gl = this.gl;
      const [w, h] = this.resize();
      gl.disable(gl.SCISSOR_TEST);
      gl.viewport(0, 0, w, h);
      gl.clearColor(BACKGROUND[0], BACKGROUND[1], BACKGROUND[2], 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      gl.useProgram(this.program);
      const dpr = window.devicePixelRatio || 1;
      gl.uniform1f(this.loc.size, this.pointSize * dpr);
      gl.uniform1f(this.loc.round, this.pointSize * dpr >= 3 ? 1 : 0);
      const { input, output } = this.clouds;
      const one = (cloud, x, width, aspect) => {
        if (!cloud) return;
        gl.enable(gl.SCISSOR_TEST);
        gl.scissor(x, 0, width, h);
        gl.uniformMatrix4fv(this.loc.mvp, false, this.matrix(aspect));
        gl.bindVertexArray(cloud.vao);
        gl.drawArrays(gl.POINTS, 0, this.moving ? Math.min(cloud.count, MOVING_POINTS) : cloud.count);
      };
      if (this.mode === 'side') {
        const half = Math.floor(w / 2);
        gl.viewport(0, 0, half, h);
        one(input, 0, half, half / h);
        gl.viewport(half, 0, w - half, h);
        one(output, half, w - half, (w - half) / h);
      } else if (this.mode === 'split') {
        const x = Math.round(this.split * w);
        one(input, 0, x, w / h);
        one(output, x, w - x, w / h);
      } else {
        one(this.mode === 'input' ? input : output, 0, w, w / h);
      }
      gl.bindVertexArray(null);
      gl.disable(gl.SCISSOR_TEST);
    }

    /** Pixels of the drawing buffer that are not background (drawn just now,
     *  so the buffer is still there to read). */
    drawnPixels() {
      this.draw();
      const gl = this.gl;
      const [w, h] = [this.canvas.width, this.canvas.height];
      const px = new Uint8Array(w * h * 4);
      gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
      const bg = BACKGROUND.map((c) => Math.round(c * 255));
      let n = 0;
      for (let i = 0; i < px.length; i += 4) {
        if (Math.abs(px[i] - bg[0]) + Math.abs(px[i + 1] - bg[1]) + Math.abs(px[i + 2] - bg[2]) > 6) n++;
      }
      return { drawn: n, total: w * h };
    }
  }

  // ----------------------------------------------------------------- data

  // The API key, when the server requires one: asked for on the first 401,
  // kept for this tab only (sessionStorage: gone when the tab closes) and
  // sent on every call. The page itself needs no key.
  const KEY_STORE = 'hybridpf-api-key';

  async function api(url, init = {}) {
    for (let attempt = 0; ; attempt++) {
      const key = sessionStorage.getItem(KEY_STORE);
      const headers = new Headers(init.headers || {});
      if (key) headers.set('authorization', `Bearer ${key}`);
      const res = await fetch(url, { ...init, headers });
      if (res.status !== 401 || attempt >= 3) return res;
      const entered = window.prompt(key
        ? 'The server refused that API key. API key:'
        : 'This server requires an API key:');
      if (!entered || !entered.trim()) return res;
      sessionStorage.setItem(KEY_STORE, entered.trim());
    }
  }

  /** Points of the answer of /v1/points: float32 x, y, z relative to origin. */
  async function decodePoints(bytes, origin) {
    const query = origin ? `?origin=${origin.join(',')}` : '';
    const res = await api(`/v1/points${query}`, {
      method: 'POST',
      headers: { 'content-type': 'application/octet-stream' },
      body: bytes,
    });
    if (!res.ok) throw await serverError(res);
    const positions = new Float32Array(await res.arrayBuffer());
    return {
      positions,
      count: Number(res.headers.get('x-point-count')),
      origin: (res.headers.get('x-origin') || '0,0,0').split(',').map(Number),
      format: res.headers.get('x-format') || '',
    };
  }

  /** The server's own words for a refusal. */
  async function serverError(res) {
    const text = await res.text();
    let message = text;
    try {
      const body = JSON.parse(text);
      if (body && typeof body.error === 'string') message = body.error;
    } catch (_) { /* not JSON: the text as it came */ }
    const err = new Error(message || res.statusText);
    err.status = res.status;
    return err;
  }

  /** Indices of points finite in every given cloud (organised PCD files
   *  carry NaN where the scanner had no return). */
  function finiteIndices(...clouds) {
    const n = clouds[0].length / 3;
    const keep = new Uint32Array(n);
    let m = 0;
    for (let i = 0; i < n; i++) {
      let ok = true;
      for (const c of clouds) {
        if (!(Number.isFinite(c[3 * i]) && Number.isFinite(c[3 * i + 1]) && Number.isFinite(c[3 * i + 2]))) {
          ok = false;
          break;
        }
      }
      if (ok) keep[m++] = i;
    }
    return keep.subarray(0, m);
  }

  /** The same shuffled order for every cloud of one file (fixed seed), so
   *  that input, output and values stay paired point by point. */
  function shuffledIndices(indices) {
    const order = Uint32Array.from(indices);
    let seed = 0x9e3779b9;
    for (let i = order.length - 1; i > 0; i--) {
      seed = (Math.imul(seed, 1664525) + 1013904223) >>> 0;
      const j = Math.floor((seed / 4294967296) * (i + 1));
      const t = order[i];
      order[i] = order[j];
      order[j] = t;
    }
    return order;
  }

  function gather(positions, indices) {
    const out = new Float32Array(indices.length * 3);
    indices.forEach((i, k) => {
      out[3 * k] = positions[3 * i];
      out[3 * k + 1] = positions[3 * i + 1];
      out[3 * k + 2] = positions[3 * i + 2];
    });
    return out;
  }

  function bounds(positions) {
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < positions.length; i += 3) {
      for (let k = 0; k < 3; k++) {
        const v = positions[i + k];
        if (v < lo[k]) lo[k] = v;
        if (v > hi[k]) hi[k] = v;
      }
    }
    return { lo, hi };
  }

  /** The 99th percentile, so that a few far movers do not flatten the map. */
  function percentile99(values) {
    if (values.length === 0) return 0;
    const sorted = Float32Array.from(values).sort();
    return sorted[Math.floor((sorted.length - 1) * 0.99)];
  }

  // ------------------------------------------------------------------- UI

  const view = {
    renderer: null,
    info: null,
    bytes: null,
    name: '',
    input: null, // { positions (all points), origin, count, format }
    filteredUrl: null,
    job: null,
    run: 0,
  };

  function setState(s) {
    document.body.dataset.state = s;
  }

  function status(text) {
    $('status').textContent = text;
  }

  function showError(message) {
    const e = $('error');
    e.textContent = message;
    e.hidden = false;
    setState('error');
    status('');
    $('progress').hidden = true;
    // The same file may be tried again with other options.
    $('refilter').disabled = !view.bytes;
  }

  function clearError() {
    $('error').hidden = true;
    $('error').textContent = '';
  }

  function progress(fraction) {
    $('progress').hidden = fraction === null;
    if (fraction !== null) $('progress-bar').style.width = `${(100 * Math.min(Math.max(fraction, 0), 1)).toFixed(1)}%`;
  }

  function stat(id, text) {
    $(`stat-${id}`).textContent = text;
  }

  function layout() {
    const r = view.renderer;
    const twoViews = r.mode === 'split' || r.mode === 'side';
    $('divider').hidden = r.mode !== 'split' || !r.clouds.input;
    $('divider').style.left = `${100 * r.split}%`;
    const left = $('label-left');
    const right = $('label-right');
    left.hidden = !r.clouds.input;
    right.hidden = !(twoViews || r.mode === 'output') || !r.clouds.input;
    left.textContent = 'input';
    right.textContent = r.clouds.output ? 'filtered' : 'filtering…';
    if (r.mode === 'output') {
      left.hidden = true;
      right.style.left = '8px';
    } else if (r.mode === 'input') {
      right.hidden = true;
      left.style.left = '8px';
    } else {
      left.style.left = '8px';
      right.style.left = r.mode === 'side' ? 'calc(50% + 8px)' : `calc(${100 * r.split}% + 8px)`;
    }
    r.request();
  }

  function legend(max, caption) {
    const bar = $('legend-bar');
    const ctx = bar.getContext('2d');
    for (let x = 0; x < bar.width; x++) {
      const c = colourAt(x / (bar.width - 1));
      ctx.fillStyle = `rgb(${c[0]},${c[1]},${c[2]})`;
      ctx.fillRect(x, 0, 1, bar.height);
    }
    $('legend-caption').textContent = caption;
    const [lo, hi] = max;
    $('legend-min').textContent = formatValue(lo);
    $('legend-mid').textContent = formatValue((lo + hi) / 2);
    $('legend-max').textContent = `${formatValue(hi)}`;
  }

  function updateLegend() {
    const r = view.renderer;
    $('legend').hidden = r.colour === 'flat';
    if (r.colour === 'height') legend(r.heightRange, `height (${r.up}, cloud units, from the centre)`);
    else legend(r.displacementRange, r.clouds.output
      ? 'displacement (cloud units; top: 99th percentile)'
      : 'displacement (after filtering)');
  }

  /** Shows decoded clouds: `output` may be null (not filtered yet). */
  function show(input, output, reframe) {
    const r = view.renderer;
    const paired = output && output.length === input.length;
    const keep = shuffledIndices(paired ? finiteIndices(input, output) : finiteIndices(input));
    const inPos = gather(input, keep);
    const values = new Float32Array(keep.length);
    let outPos = null;
    if (output) {
      outPos = paired ? gather(output, keep) : gather(output, shuffledIndices(finiteIndices(output)));
      if (paired) {
        for (let k = 0; k < keep.length; k++) {
          const dx = outPos[3 * k] - inPos[3 * k];
          const dy = outPos[3 * k + 1] - inPos[3 * k + 1];
          const dz = outPos[3 * k + 2] - inPos[3 * k + 2];
          values[k] = Math.sqrt(dx * dx + dy * dy + dz * dz);
        }
      }
    }
    if (reframe) {
      r.frame(bounds(inPos));
      // Dots that fill the surface without blotting it: larger for sparse clouds.
      r.pointSize = Math.min(6, Math.max(1.5, Math.round(2 * Math.sqrt(2e5 / Math.max(keep.length, 1))) / 2));
      $('size').value = String(r.pointSize);
    }
    const max = percentile99(values);
    // Nothing moved (steps 0): an honest 0 to 0 scale.
    r.displacementRange = [0, max > 0 ? max : 0];
    r.upload('input', inPos, values);
    if (outPos) {
      // Removed outliers leave the clouds unpaired: the output is drawn flat-valued.
      r.upload('output', outPos, paired ? values : new Float32Array(outPos.length / 3));
    } else {
      r.release('output');
    }
    $('drop').hidden = true;
    updateLegend();
    layout();
    return { drawn: keep.length, paired: Boolean(paired) };
  }

  function query() {
    const params = new URLSearchParams();
    const alpha = $('alpha').value.trim();
    if (alpha && alpha !== 'auto') params.set('alpha', alpha);
    const iterations = $('iterations').value.trim();
    if (iterations !== '') params.set('iterations', iterations);
    const outliers = $('outliers').value;
    if (outliers !== 'keep') params.set('outliers', outliers);
    return params.toString();
  }

  function downloadName(name) {
    const dot = name.lastIndexOf('.');
    return dot > 0 ? `${name.slice(0, dot)}.filtered${name.slice(dot)}` : `${name}.filtered`;
  }

  async function openFile(file) {
    const run = ++view.run;
    clearError();
    setState('loading');
    $('panel').hidden = false;
    $('download').hidden = true;
    ['points', 'noise', 'queue', 'inference', 'total', 'outliers'].forEach((id) => stat(id, '–'));
    stat('file', `${file.name} (${(file.size / 1e6).toFixed(2)} MB)`);
    view.name = file.name;
    view.input = null;
    view.renderer.release('input');
    view.renderer.release('output');
    layout();
    try {
      view.bytes = await file.arrayBuffer();
      const limit = view.info?.limits?.max_body_bytes ?? Infinity;
      if (view.bytes.byteLength <= limit) {
        status('Reading the cloud…');
        const input = await decodePoints(view.bytes, null);
        if (run !== view.run) return;
        view.input = input;
        if (input.count > JOB_POINTS) $('as-job').checked = true;
        stat('points', input.count.toLocaleString('en'));
        show(input.positions, null, true);
      } else if (!view.info?.jobs) {
        throw new Error(`The file is ${view.bytes.byteLength} bytes, over this server's ${limit}-byte limit, and its jobs API is off.`);
      }
      await filter(run);
    } catch (e) {
      if (run === view.run) showError(e.message);
    }
  }

  async function filter(run) {
    setState('filtering');
    clearError();
    $('refilter').disabled = true;
    const started = performance.now();
    const useJob = view.info?.jobs && (!view.input || $('as-job').checked);
    let blob;
    if (useJob) {
      blob = await filterAsJob(run, started);
    } else {
      status('Filtering…');
      progress(null);
      const res = await api(`/filter?${query()}`, {
        method: 'POST',
        headers: { 'content-type': 'application/octet-stream' },
        body: view.bytes,
      });
      if (!res.ok) throw await serverError(res);
      blob = await res.blob();
      const h = (name) => res.headers.get(name);
      stat('points', Number(h('x-point-count')).toLocaleString('en'));
      const level = h('x-noise-level');
      stat('noise', level === null ? 'not estimated (α or steps given)' : `${(100 * Number(level)).toFixed(2)} % of the radius`);
      stat('queue', formatSeconds(Number(h('x-queue-time'))));
      stat('inference', formatSeconds(Number(h('x-inference-time'))));
      stat('total', formatSeconds(Number(h('x-total-time'))));
      const outliers = h('x-outliers');
      stat('outliers', outliers === null ? 'kept (not tested)'
        : `${Number(outliers).toLocaleString('en')} found, ${Number(h('x-removed-points')).toLocaleString('en')} removed`);
    }
    if (run !== view.run) return;
    if (view.filteredUrl) URL.revokeObjectURL(view.filteredUrl);
    view.filteredUrl = URL.createObjectURL(blob);
    const link = $('download');
    link.href = view.filteredUrl;
    link.download = downloadName(view.name);
    link.hidden = false;
    if (view.input) {
      status('Reading the filtered cloud…');
      const output = await decodePoints(await blob.arrayBuffer(), view.input.origin);
      if (run !== view.run) return;
      const shown = show(view.input.positions, output.positions, false);
      status(`${shown.drawn.toLocaleString('en')} points drawn${shown.paired ? '' : ' (outliers removed: output not paired with input, drawn flat)'}; filtered in ${formatSeconds((performance.now() - started) / 1000)} from here.`);
    } else {
      status('Too large to draw here: the filtered file is ready to download.');
    }
    progress(null);
    $('refilter').disabled = false;
    setState('done');
  }

  async function filterAsJob(run, started) {
    status('Submitting a job…');
    progress(0);
    const res = await api(`/v1/jobs?${query()}`, {
      method: 'POST',
      headers: { 'content-type': 'application/octet-stream' },
      body: view.bytes,
    });
    if (!res.ok) throw await serverError(res);
    let job = await res.json();
    view.job = job;
    $('cancel').hidden = false;
    try {
      while (job.state === 'queued' || job.state === 'running') {
        await new Promise((ok) => setTimeout(ok, 500));
        if (run !== view.run) return null;
        const poll = await api(job.url);
        if (!poll.ok) throw await serverError(poll);
        job = await poll.json();
        const total = job.points_total || 0;
        progress(total ? job.points_done / total : 0);
        const eta = job.eta_s != null ? `, about ${formatSeconds(job.eta_s)} left` : '';
        status(`Job ${job.state}: ${job.points_done.toLocaleString('en')} of ${total.toLocaleString('en')} points, tile ${job.tiles_done} of ${job.tiles_total}${eta}`);
      }
    } finally {
      $('cancel').hidden = true;
      view.job = null;
    }
    if (job.state !== 'done') throw new Error(job.error || `The job was ${job.state}.`);
    const result = await api(job.result_url);
    if (!result.ok) throw await serverError(result);
    stat('points', Number(job.points_total).toLocaleString('en'));
    stat('noise', 'not reported for jobs');
    stat('queue', '–');
    stat('inference', '–');
    const took = job.finished_unix_s && job.started_unix_s ? job.finished_unix_s - job.started_unix_s : (performance.now() - started) / 1000;
    stat('total', `${formatSeconds(took)} (job)`);
    stat('outliers', '–');
    return result.blob();
  }

  function bindControls() {
    const r = view.renderer;
    const canvas = $('canvas');
    $('file').addEventListener('change', (e) => {
      const f = e.target.files && e.target.files[0];
      if (f) openFile(f);
      e.target.value = '';
    });
    ['dragenter', 'dragover'].forEach((t) => window.addEventListener(t, (e) => {
      e.preventDefault();
      document.body.classList.add('dragover');
    }));
    ['dragleave', 'drop'].forEach((t) => window.addEventListener(t, (e) => {
      e.preventDefault();
      document.body.classList.remove('dragover');
    }));
    window.addEventListener('drop', (e) => {
      const f = e.dataTransfer && e.dataTransfer.files[0];
      if (f) openFile(f);
    });
    $('refilter').addEventListener('click', () => {
      if (!view.bytes) return;
      const run = ++view.run;
      filter(run).catch((e) => run === view.run && showError(e.message));
    });
    $('cancel').addEventListener('click', () => {
      if (view.job) api(view.job.url, { method: 'DELETE' });
    });
    $('up').addEventListener('change', (e) => { r.setUp(e.target.value); updateLegend(); });
    $('mode').addEventListener('change', (e) => { r.mode = e.target.value; layout(); });
    $('size').addEventListener('input', (e) => { r.pointSize = Number(e.target.value); r.request(); });
    $('colour').addEventListener('change', (e) => { r.setColouring(e.target.value); updateLegend(); });

    let drag = null;
    canvas.addEventListener('contextmenu', (e) => e.preventDefault());
    canvas.addEventListener('pointerdown', (e) => {
      drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.button === 1 || e.shiftKey };
      canvas.setPointerCapture(e.pointerId);
      canvas.classList.add('dragging');
    });
    canvas.addEventListener('pointermove', (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x;
      const dy = e.clientY - drag.y;
      drag.x = e.clientX;
      drag.y = e.clientY;
      if (drag.pan) r.pan(dx, dy);
      else r.orbit(dx, dy);
    });
    const end = () => { drag = null; canvas.classList.remove('dragging'); };
    canvas.addEventListener('pointerup', end);
    canvas.addEventListener('pointercancel', end);
    canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      r.zoom(e.deltaMode === 1 ? e.deltaY * 33 : e.deltaY);
    }, { passive: false });
    canvas.addEventListener('dblclick', () => r.resetCamera());

    const divider = $('divider');
    divider.addEventListener('pointerdown', (e) => {
      divider.setPointerCapture(e.pointerId);
      const move = (m) => {
        const box = canvas.getBoundingClientRect();
        r.split = Math.min(1, Math.max(0, (m.clientX - box.left) / box.width));
        layout();
      };
      const up = () => {
        divider.removeEventListener('pointermove', move);
        divider.removeEventListener('pointerup', up);
      };
      divider.addEventListener('pointermove', move);
      divider.addEventListener('pointerup', up);
    });
    window.addEventListener('resize', () => r.request());
  }

  async function loadInfo() {
    try {
      const res = await api('/v1/info');
      if (!res.ok) throw await serverError(res);
      view.info = await res.json();
      const i = view.info;
      stat('server', `${i.architecture} ${i.preset || ''} on ${i.backend}${i.placeholder ? ' (placeholder model)' : ''}`);
      if (!i.jobs) {
        $('as-job').disabled = true;
        $('as-job').parentElement.title = 'The jobs API is off on this server';
      }
    } catch (e) {
      stat('server', `unknown (${e.message})`);
    }
  }

  /** For the browser test and the frame-rate benchmark
   *  (tools/browser/): draw given clouds, count drawn pixels, time frames. */
  function testHooks() {
    return {
      show: (input, output) => show(input, output, true),
      drawnPixels: () => view.renderer.drawnPixels(),
      /** Frames drawn per second while orbiting: through requestAnimationFrame
       *  (capped at the display's rate), and drawn back to back with a
       *  finish after each (the renderer's own cost). */
      async measureFps(seconds = 3, moving = false) {
        const r = view.renderer;
        r.moving = moving;
        let frames = 0;
        const start = performance.now();
        await new Promise((done) => {
          const tick = () => {
            r.camera.yaw += 0.01;
            r.draw();
            frames++;
            if (performance.now() - start < seconds * 1000) requestAnimationFrame(tick);
            else done();
          };
          requestAnimationFrame(tick);
        });
        const rafFps = frames / ((performance.now() - start) / 1000);
        const gl = r.gl;
        const pixel = new Uint8Array(4);
        let drawn = 0;
        const t0 = performance.now();
        while (performance.now() - t0 < seconds * 1000) {
          r.camera.yaw += 0.01;
          r.draw();
          gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel); // waits for the frame
          drawn++;
        }
        const ms = (performance.now() - t0) / drawn;
        r.moving = false;
        return { rafFps, frameMs: ms, boundFps: 1000 / ms, canvas: [r.canvas.width, r.canvas.height] };
      },
    };
  }

  async function main() {
    try {
      view.renderer = new Renderer($('canvas'));
    } catch (e) {
      showError(e.message);
      return;
    }
    bindControls();
    updateLegend();
    layout();
    window.hybridpfViewer = testHooks();
    await loadInfo();
    document.body.dataset.ready = 'true';
  }

  main();
})();
