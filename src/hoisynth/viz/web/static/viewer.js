/* hoisynth web viewer: plays hand-object interaction sequences with a small WebGL renderer.
 *
 * No third-party code and no network access: the payload (built by hoisynth.viz.web.payload) is
 * either inline in the page (<script id="hoisynth-payload" type="application/json">) or fetched
 * from the same local server (data-src). Its arrays are zlib blobs, inflated with the browser's
 * DecompressionStream. World frame: z-up, metres; the table top is the plane z = 0.
 *
 * Rendering: per-vertex normals recomputed each frame for the hands, Lambert + hemisphere
 * ambient shading with a key light and a head light, a planar drop shadow (stencilled so it
 * never darkens twice), a fading table plane with a 5 cm grid and a soft background gradient.
 *
 * Testing API: window.hoisynthViewer = {ready, setFrame, step, play, pause, toggle, setSpeed,
 * setLayout, setContacts, setCamera, resetCamera, state, handVertex, contactCount}.
 */
(function () {
  "use strict";

  const COLORS = {
    skin: [[0.95, 0.77, 0.65], [0.62, 0.78, 0.93], [0.66, 0.86, 0.66], [0.90, 0.74, 0.92]],
    object: [[0.40, 0.58, 0.84], [0.93, 0.64, 0.36], [0.55, 0.55, 0.78], [0.45, 0.72, 0.68]],
    scene: [0.80, 0.77, 0.72],
    contact: [0.90, 0.12, 0.10],
    floor: [0.925, 0.915, 0.895],
    grid: [0.60, 0.60, 0.62],
    bgTop: [0.975, 0.98, 0.99],
    bgBottom: [0.80, 0.835, 0.88],
    shadow: [0.18, 0.20, 0.26, 0.20],
  };
  const KEY_LIGHT = normalize3([0.35, -0.45, 0.82]); // from upper front-right, world frame
  const SHADOW_DIR = normalize3([-0.12, 0.18, -1.0]); // light travel direction for the shadow
  const FOV_Y = (38 * Math.PI) / 180;
  const SPEEDS = [0.25, 0.5, 1, 1.5, 2];

  // ------------------------------------------------------------------ small math helpers
  function normalize3(v) {
    const n = Math.hypot(v[0], v[1], v[2]) || 1;
    return [v[0] / n, v[1] / n, v[2] / n];
  }
  function cross3(a, b) {
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  }
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1,
      0, 0, 2 * far * near * nf, 0]);
  }
  function lookAt(eye, target, up) {
    const z = normalize3([eye[0] - target[0], eye[1] - target[1], eye[2] - target[2]]);
    const x = normalize3(cross3(up, z));
    const y = cross3(z, x);
    const d = (a) => -(a[0] * eye[0] + a[1] * eye[1] + a[2] * eye[2]);
    return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
      d(x), d(y), d(z), 1]);
  }

  // ------------------------------------------------------------------ payload decoding
  function b64ToBytes(text) {
    const bin = atob(text);
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }
  async function inflate(bytes) {
    if (typeof DecompressionStream === "undefined") {
      throw new Error("this browser lacks DecompressionStream; use a current Chrome, Firefox or Safari");
    }
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
    return new Uint8Array(await new Response(stream).arrayBuffer());
  }
  async function unblob(blob) {
    let bytes = b64ToBytes(blob.b64);
    if (blob.codec === "zlib") bytes = await inflate(bytes);
    else if (blob.codec !== "raw") throw new Error("unknown blob codec " + blob.codec);
    const buf = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
    switch (blob.dtype) {
      case "<f4": return new Float32Array(buf);
      case "<u4": return new Uint32Array(buf);
      case "<u2": return new Uint16Array(buf);
      case "|u1": return new Uint8Array(buf);
      default: throw new Error("unknown blob dtype " + blob.dtype);
    }
  }
  // Inverse of payload._encode_vertices: byte planes -> uint16 deltas -> running sum -> metres.
  async function decodeVertices(enc) {
    const T = enc.shape[0], V = enc.shape[1];
    const planes = await unblob(enc.data);
    const N = 3 * V * T;
    if (planes.length !== 2 * N) throw new Error("hand vertex blob has the wrong size");
    const out = new Float32Array(T * V * 3);
    for (let c = 0; c < 3; c++) {
      const origin = enc.origin[c], step = enc.step[c];
      for (let v = 0; v < V; v++) {
        const base = (c * V + v) * T;
        let q = 0;
        for (let t = 0; t < T; t++) {
          const k = base + t;
          q = (q + (planes[k] | (planes[N + k] << 8))) & 0xffff;
          out[(t * V + v) * 3 + c] = origin + q * step;
        }
      }
    }
    return out;
  }
  async function decodeSequence(s, index) {
    const obj = s.object;
    const seq = {
      index, label: s.label, role: s.role, fps: s.fps, T: s.num_frames, texts: s.texts || {},
      labels: s.labels || {}, objectName: s.object_name,
      object: {
        pos: await unblob(obj.vertices), faces: await unblob(obj.faces),
        rot: await unblob(obj.rotation), tr: await unblob(obj.translation),
      },
      hands: [], frame: -1, scene: null,
    };
    if (s.scene) { // a scene's parts but the table (wall, shelves, boxes): one static mesh
      const pos = await unblob(s.scene.vertices), faces = await unblob(s.scene.faces);
      seq.scene = { pos, faces, normals: vertexNormals(pos, 0, pos.length / 3, faces,
        new Float32Array(pos.length)) };
    }
    seq.object.normals = vertexNormals(seq.object.pos, 0, seq.object.pos.length / 3,
      seq.object.faces, new Float32Array(seq.object.pos.length));
    for (const h of s.hands) {
      const V = h.num_vertices;
      const hand = {
        side: h.side, V, faces: await unblob(h.faces), verts: await decodeVertices(h.vertices),
        contactBits: await unblob(h.contacts.data), nb: Math.ceil(V / 8),
        normals: new Float32Array(V * 3), contact: new Float32Array(V), contactCount: 0,
      };
      seq.hands.push(hand);
    }
    return seq;
  }

  // Area-weighted vertex normals of positions pos[offset*3 ...] (V vertices) into out.
  function vertexNormals(pos, offset, V, faces, out) {
    out.fill(0);
    const o = offset * 3;
    for (let f = 0; f < faces.length; f += 3) {
      const a = faces[f] * 3, b = faces[f + 1] * 3, c = faces[f + 2] * 3;
      const ax = pos[o + a], ay = pos[o + a + 1], az = pos[o + a + 2];
      const ux = pos[o + b] - ax, uy = pos[o + b + 1] - ay, uz = pos[o + b + 2] - az;
      const vx = pos[o + c] - ax, vy = pos[o + c + 1] - ay, vz = pos[o + c + 2] - az;
      const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      out[a] += nx; out[a + 1] += ny; out[a + 2] += nz;
      out[b] += nx; out[b + 1] += ny; out[b + 2] += nz;
      out[c] += nx; out[c + 1] += ny; out[c + 2] += nz;
    }
    for (let i = 0; i < V * 3; i += 3) {
      const n = Math.hypot(out[i], out[i + 1], out[i + 2]) || 1;
      out[i] /= n; out[i + 1] /= n; out[i + 2] /= n;
    }
    return out;
  }

  // ------------------------------------------------------------------ WebGL renderer
  // Uniforms shared by both stages must agree in precision: use highp where the GPU has it.
  const FS_PRECISION = `
    #ifdef GL_FRAGMENT_PRECISION_HIGH
    precision highp float;
    #else
    precision mediump float;
    #endif`;
  const MESH_VS = `
    attribute vec3 aPos; attribute vec3 aNrm; attribute float aContact;
    uniform mat4 uProj; uniform mat4 uView; uniform mat3 uRot; uniform vec3 uTrans;
    uniform float uShadow; uniform vec3 uShadowDir;
    varying vec3 vN; varying vec3 vW; varying float vC;
    void main() {
      vec3 w = uRot * aPos + uTrans;
      if (uShadow > 0.5) { w = w - uShadowDir * ((w.z - 0.0006) / uShadowDir.z); }
      vW = w; vN = uRot * aNrm; vC = aContact;
      gl_Position = uProj * uView * vec4(w, 1.0);
    }`;
  const MESH_FS = FS_PRECISION + `
    uniform vec3 uColor; uniform vec3 uContactColor; uniform vec3 uKey; uniform vec3 uEye;
    uniform float uShadow; uniform vec4 uShadowColor;
    varying vec3 vN; varying vec3 vW; varying float vC;
    void main() {
      if (uShadow > 0.5) { gl_FragColor = uShadowColor; return; }
      vec3 n = normalize(vN);
      vec3 toEye = normalize(uEye - vW);
      if (dot(n, toEye) < 0.0) n = -n;  // two-sided: open or thin meshes still shade
      vec3 base = mix(uColor, uContactColor, smoothstep(0.25, 0.75, vC));
      float hemi = mix(0.30, 0.42, 0.5 + 0.5 * n.z);
      float key = max(dot(n, uKey), 0.0);
      float head = max(dot(n, toEye), 0.0);
      gl_FragColor = vec4(base * (hemi + 0.50 * key + 0.28 * head), 1.0);
    }`;
  const FLAT_VS = `
    attribute vec3 aPos; uniform mat4 uProj; uniform mat4 uView; varying vec3 vW;
    void main() { vW = aPos; gl_Position = uProj * uView * vec4(aPos, 1.0); }`;
  const FLAT_FS = FS_PRECISION + `
    uniform vec4 uColor; uniform vec3 uCenter; uniform float uRadius; varying vec3 vW;
    void main() {
      float r = length(vW.xy - uCenter.xy) / uRadius;
      gl_FragColor = vec4(uColor.rgb, uColor.a * (1.0 - smoothstep(0.45, 1.0, r)));
    }`;
  const BG_VS = `
    attribute vec2 aPos; varying float vY;
    void main() { vY = aPos.y * 0.5 + 0.5; gl_Position = vec4(aPos, 0.0, 1.0); }`;
  const BG_FS = FS_PRECISION + `
    uniform vec3 uTop; uniform vec3 uBottom; varying float vY;
    void main() { gl_FragColor = vec4(mix(uBottom, uTop, smoothstep(0.0, 1.0, vY)), 1.0); }`;

  function makeProgram(gl, vsText, fsText, attribs) {
    const compile = (type, text) => {
      const sh = gl.createShader(type);
      gl.shaderSource(sh, text);
      gl.compileShader(sh);
      if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
      return sh;
    };
    const prog = gl.createProgram();
    gl.attachShader(prog, compile(gl.VERTEX_SHADER, vsText));
    gl.attachShader(prog, compile(gl.FRAGMENT_SHADER, fsText));
    attribs.forEach((name, i) => gl.bindAttribLocation(prog, i, name));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
    const uniforms = {};
    const count = gl.getProgramParameter(prog, gl.ACTIVE_UNIFORMS);
    for (let i = 0; i < count; i++) {
      const name = gl.getActiveUniform(prog, i).name;
      uniforms[name] = gl.getUniformLocation(prog, name);
    }
    return { prog, u: uniforms };
  }

  class Renderer {
    constructor(canvas) {
      const attrs = { antialias: true, preserveDrawingBuffer: true, stencil: true, alpha: false };
      let gl = canvas.getContext("webgl2", attrs);
      this.webgl = 2;
      if (!gl) {
        gl = canvas.getContext("webgl", attrs) || canvas.getContext("experimental-webgl", attrs);
        this.webgl = 1;
        if (gl) this.uint32 = !!gl.getExtension("OES_element_index_uint");
      } else {
        this.uint32 = true;
      }
      if (!gl) throw new Error("WebGL is not available in this browser");
      this.gl = gl;
      this.canvas = canvas;
      this.mesh = makeProgram(gl, MESH_VS, MESH_FS, ["aPos", "aNrm", "aContact"]);
      this.flat = makeProgram(gl, FLAT_VS, FLAT_FS, ["aPos"]);
      this.bg = makeProgram(gl, BG_VS, BG_FS, ["aPos"]);
      this.bgBuf = this.buffer(new Float32Array([-1, -1, 3, -1, -1, 3]));
      this.identity = new Float32Array([1, 0, 0, 0, 1, 0, 0, 0, 1]);
      this.floor = null;
      const dbg = gl.getExtension("WEBGL_debug_renderer_info");
      this.rendererName = String(gl.getParameter(dbg ? dbg.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    }
    buffer(data, target, usage) {
      const gl = this.gl;
      const buf = gl.createBuffer();
      gl.bindBuffer(target || gl.ARRAY_BUFFER, buf);
      gl.bufferData(target || gl.ARRAY_BUFFER, data, usage || gl.STATIC_DRAW);
      return buf;
    }
    indexBuffer(faces, numVertices) {
      const gl = this.gl;
      let data = faces, type = gl.UNSIGNED_INT;
      if (numVertices <= 65536) { data = new Uint16Array(faces); type = gl.UNSIGNED_SHORT; }
      else if (!this.uint32) throw new Error("mesh too large for this browser's WebGL");
      return { buf: this.buffer(data, gl.ELEMENT_ARRAY_BUFFER), type, count: faces.length };
    }
    upload(buf, data) {
      const gl = this.gl;
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.bufferSubData(gl.ARRAY_BUFFER, 0, data);
    }
    prepareSequence(seq) {
      const gl = this.gl, o = seq.object;
      const nv = o.pos.length / 3;
      o.gl = { pos: this.buffer(o.pos), nrm: this.buffer(o.normals), contact: null,
        idx: this.indexBuffer(o.faces, nv) };
      if (seq.scene) {
        const sc = seq.scene;
        sc.gl = { pos: this.buffer(sc.pos), nrm: this.buffer(sc.normals), contact: null,
          idx: this.indexBuffer(sc.faces, sc.pos.length / 3) };
      }
      for (const h of seq.hands) {
        h.gl = {
          pos: this.buffer(h.verts.subarray(0, h.V * 3), gl.ARRAY_BUFFER, gl.DYNAMIC_DRAW),
          nrm: this.buffer(h.normals, gl.ARRAY_BUFFER, gl.DYNAMIC_DRAW),
          contact: this.buffer(h.contact, gl.ARRAY_BUFFER, gl.DYNAMIC_DRAW),
          idx: this.indexBuffer(h.faces, h.V),
        };
      }
    }
    setFloor(center, radius) {
      const gl = this.gl;
      const [cx, cy] = center, r = radius, z = -0.0004;
      if (this.floor) { gl.deleteBuffer(this.floor.quad); gl.deleteBuffer(this.floor.lines); }
      const quad = new Float32Array([cx - r, cy - r, z, cx + r, cy - r, z, cx + r, cy + r, z,
        cx - r, cy - r, z, cx + r, cy + r, z, cx - r, cy + r, z]);
      const spacing = r > 2.5 ? 0.25 : r > 1.2 ? 0.1 : 0.05;
      const lines = [];
      const x0 = Math.floor((cx - r) / spacing) * spacing, y0 = Math.floor((cy - r) / spacing) * spacing;
      for (let x = x0; x <= cx + r; x += spacing) lines.push(x, cy - r, 0.0002, x, cy + r, 0.0002);
      for (let y = y0; y <= cy + r; y += spacing) lines.push(cx - r, y, 0.0002, cx + r, y, 0.0002);
      this.floor = { quad: this.buffer(quad), lines: this.buffer(new Float32Array(lines)),
        nLines: lines.length / 3, center: [cx, cy, 0], radius: r };
    }
    resize() {
      const dpr = window.devicePixelRatio || 1;
      const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
      const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
      if (this.canvas.width !== w || this.canvas.height !== h) {
        this.canvas.width = w; this.canvas.height = h;
      }
      return dpr;
    }
    // items: [{seq, tint}] drawn in the pixel rect [x, y, w, h] (y from the top).
    drawPanel(rect, camera, items, showContacts) {
      const gl = this.gl;
      const [x, y, w, h] = rect;
      const glY = this.canvas.height - y - h;
      gl.viewport(x, glY, w, h);
      gl.scissor(x, glY, w, h);
      gl.enable(gl.SCISSOR_TEST);
      gl.clearColor(1, 1, 1, 1);
      gl.clearStencil(0);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT | gl.STENCIL_BUFFER_BIT);

      // Background gradient.
      gl.disable(gl.DEPTH_TEST);
      gl.useProgram(this.bg.prog);
      gl.uniform3fv(this.bg.u.uTop, COLORS.bgTop);
      gl.uniform3fv(this.bg.u.uBottom, COLORS.bgBottom);
      this.attrib(0, this.bgBuf, 2);
      this.noAttrib(1); this.noAttrib(2);
      gl.drawArrays(gl.TRIANGLES, 0, 3);

      const eye = camera.eye();
      const proj = perspective(FOV_Y, w / h, camera.dist * 0.02, camera.dist * 60);
      const view = lookAt(eye, camera.target, [0, 0, 1]);

      // Table plane with a fading grid, blended into the background.
      gl.enable(gl.BLEND);
      gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LEQUAL);
      const f = this.floor;
      if (f) {
        gl.useProgram(this.flat.prog);
        gl.uniformMatrix4fv(this.flat.u.uProj, false, proj);
        gl.uniformMatrix4fv(this.flat.u.uView, false, view);
        gl.uniform3fv(this.flat.u.uCenter, f.center);
        gl.uniform1f(this.flat.u.uRadius, f.radius);
        gl.depthMask(false);
        gl.uniform4fv(this.flat.u.uColor, [...COLORS.floor, 1.0]);
        this.attrib(0, f.quad, 3);
        gl.drawArrays(gl.TRIANGLES, 0, 6);
        gl.uniform4fv(this.flat.u.uColor, [...COLORS.grid, 0.55]);
        this.attrib(0, f.lines, 3);
        gl.drawArrays(gl.LINES, 0, f.nLines);
        gl.depthMask(true);
      }

      gl.useProgram(this.mesh.prog);
      const u = this.mesh.u;
      gl.uniformMatrix4fv(u.uProj, false, proj);
      gl.uniformMatrix4fv(u.uView, false, view);
      gl.uniform3fv(u.uKey, KEY_LIGHT);
      gl.uniform3fv(u.uEye, eye);
      gl.uniform3fv(u.uShadowDir, SHADOW_DIR);
      gl.uniform4fv(u.uShadowColor, COLORS.shadow);
      gl.uniform3fv(u.uContactColor, COLORS.contact);

      // Drop shadows: flattened meshes, each pixel darkened once (stencil).
      gl.uniform1f(u.uShadow, 1);
      gl.depthMask(false);
      gl.enable(gl.STENCIL_TEST);
      gl.stencilFunc(gl.EQUAL, 0, 0xff);
      gl.stencilOp(gl.KEEP, gl.KEEP, gl.INCR);
      for (const it of items) this.drawSequence(it.seq, it.tint, false);
      gl.disable(gl.STENCIL_TEST);
      gl.depthMask(true);
      gl.disable(gl.BLEND);

      gl.uniform1f(u.uShadow, 0);
      for (const it of items) this.drawSequence(it.seq, it.tint, showContacts);
      gl.disable(gl.SCISSOR_TEST);
    }
    attrib(loc, buf, size) {
      const gl = this.gl;
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, size, gl.FLOAT, false, 0, 0);
    }
    noAttrib(loc) {
      this.gl.disableVertexAttribArray(loc);
      this.gl.vertexAttrib1f(loc, 0);
    }
    drawMesh(g, withContact) {
      const gl = this.gl;
      this.attrib(0, g.pos, 3);
      this.attrib(1, g.nrm, 3);
      if (withContact) this.attrib(2, g.contact, 1);
      else this.noAttrib(2);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, g.idx.buf);
      gl.drawElements(gl.TRIANGLES, g.idx.count, g.idx.type, 0);
    }
    drawSequence(seq, tint, showContacts) {
      const gl = this.gl, u = this.mesh.u, t = seq.frame;
      const o = seq.object;
      if (seq.scene) {
        gl.uniformMatrix3fv(u.uRot, false, this.identity);
        gl.uniform3f(u.uTrans, 0, 0, 0);
        gl.uniform3fv(u.uColor, COLORS.scene);
        this.drawMesh(seq.scene.gl, false);
      }
      gl.uniformMatrix3fv(u.uRot, false, transpose3(o.rot, t * 9));
      gl.uniform3f(u.uTrans, o.tr[t * 3], o.tr[t * 3 + 1], o.tr[t * 3 + 2]);
      gl.uniform3fv(u.uColor, COLORS.object[tint % COLORS.object.length]);
      this.drawMesh(o.gl, false);
      gl.uniformMatrix3fv(u.uRot, false, this.identity);
      gl.uniform3f(u.uTrans, 0, 0, 0);
      gl.uniform3fv(u.uColor, COLORS.skin[tint % COLORS.skin.length]);
      for (const h of seq.hands) this.drawMesh(h.gl, showContacts);
    }
  }
  // Row-major (T, 3, 3) rotation at offset -> column-major mat3 for uniformMatrix3fv.
  function transpose3(m, o) {
    return new Float32Array([m[o], m[o + 3], m[o + 6], m[o + 1], m[o + 4], m[o + 7],
      m[o + 2], m[o + 5], m[o + 8]]);
  }

  // ------------------------------------------------------------------ camera
  class OrbitCamera {
    constructor() { this.target = [0, 0, 0]; this.az = 0; this.el = 0.4; this.dist = 1; }
    eye() {
      const ce = Math.cos(this.el);
      return [this.target[0] + this.dist * ce * Math.sin(this.az),
        this.target[1] - this.dist * ce * Math.cos(this.az),
        this.target[2] + this.dist * Math.sin(this.el)];
    }
    rotate(dx, dy) {
      this.az -= dx * 0.008;
      this.el = Math.max(-1.45, Math.min(1.52, this.el + dy * 0.008));
    }
    pan(dx, dy, heightPx) {
      const eye = this.eye();
      const fwd = normalize3([this.target[0] - eye[0], this.target[1] - eye[1], this.target[2] - eye[2]]);
      const right = normalize3(cross3(fwd, [0, 0, 1]));
      const up = cross3(right, fwd);
      const s = (2 * this.dist * Math.tan(FOV_Y / 2)) / heightPx;
      for (let i = 0; i < 3; i++) this.target[i] += (-dx * right[i] + dy * up[i]) * s;
    }
    zoom(factor) { this.dist = Math.max(0.03, Math.min(50, this.dist * factor)); }
  }

  // ------------------------------------------------------------------ the viewer
  class Viewer {
    constructor(payload, renderer) {
      this.payload = payload;
      this.r = renderer;
      this.seqs = [];
      this.camera = new OrbitCamera();
      this.playing = false;
      this.speed = 1;
      this.time = 0;
      this.showContacts = true;
      this.layout = payload.layout === "overlay" ? "overlay" : "side";
      this.dirty = true;
      this.drawCount = 0;
      this.lastTick = null;
    }
    async load() {
      for (let i = 0; i < this.payload.sequences.length; i++) {
        this.seqs.push(await decodeSequence(this.payload.sequences[i], i));
      }
      if (!this.seqs.length) throw new Error("the payload holds no sequences");
      this.fps = Math.max(...this.seqs.map((s) => s.fps));
      this.numFrames = Math.max(...this.seqs.map((s) => Math.ceil((s.T * this.fps) / s.fps - 1e-6)));
      for (const s of this.seqs) this.r.prepareSequence(s);
      this.computeBounds();
      this.resetCamera();
      this.applyFrame();
    }
    computeBounds() {
      const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
      const add = (x, y, z) => {
        if (x < lo[0]) lo[0] = x; if (y < lo[1]) lo[1] = y; if (z < lo[2]) lo[2] = z;
        if (x > hi[0]) hi[0] = x; if (y > hi[1]) hi[1] = y; if (z > hi[2]) hi[2] = z;
      };
      for (const s of this.seqs) {
        const stride = Math.max(1, Math.floor(s.T / 24));
        const p = s.object.pos;
        for (let t = 0; t < s.T; t += stride) {
          const R = s.object.rot, o = t * 9, tr = s.object.tr;
          for (let i = 0; i < p.length; i += 3 * Math.max(1, Math.floor(p.length / 3 / 400))) {
            const x = p[i], y = p[i + 1], z = p[i + 2];
            add(R[o] * x + R[o + 1] * y + R[o + 2] * z + tr[t * 3],
              R[o + 3] * x + R[o + 4] * y + R[o + 5] * z + tr[t * 3 + 1],
              R[o + 6] * x + R[o + 7] * y + R[o + 8] * z + tr[t * 3 + 2]);
          }
          for (const h of s.hands) {
            const base = t * h.V * 3;
            for (let v = 0; v < h.V; v += 7) add(h.verts[base + v * 3], h.verts[base + v * 3 + 1], h.verts[base + v * 3 + 2]);
          }
        }
      }
      lo[2] = Math.min(lo[2], 0);
      this.bounds = { lo, hi };
      const center = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])];
      const radius = Math.max(0.05, 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
      this.sceneCenter = center;
      this.sceneRadius = radius;
      this.r.setFloor(center, Math.max(0.45, 2.6 * radius));
    }
    resetCamera() {
      const c = this.camera;
      c.target = this.sceneCenter.slice();
      c.az = (32 * Math.PI) / 180;
      c.el = (26 * Math.PI) / 180;
      c.dist = this.sceneRadius / Math.sin(FOV_Y / 2);
      this.dirty = true;
    }
    frameOf(seq, g) {
      return Math.max(0, Math.min(seq.T - 1, Math.floor((g * seq.fps) / this.fps + 1e-6)));
    }
    get frame() {
      return Math.max(0, Math.min(this.numFrames - 1, Math.floor(this.time * this.fps + 1e-6)));
    }
    applyFrame() {
      const g = this.frame;
      for (const s of this.seqs) {
        const t = this.frameOf(s, g);
        if (t === s.frame) continue;
        s.frame = t;
        for (const h of s.hands) {
          const pos = h.verts.subarray(t * h.V * 3, (t + 1) * h.V * 3);
          vertexNormals(pos, 0, h.V, h.faces, h.normals);
          let count = 0;
          const row = t * h.nb;
          for (let v = 0; v < h.V; v++) {
            const bit = (h.contactBits[row + (v >> 3)] >> (v & 7)) & 1;
            h.contact[v] = bit;
            count += bit;
          }
          h.contactCount = count;
          this.r.upload(h.gl.pos, pos);
          this.r.upload(h.gl.nrm, h.normals);
          this.r.upload(h.gl.contact, h.contact);
        }
      }
      this.dirty = true;
      this.updateControls();
    }
    setFrame(i) {
      const f = Math.max(0, Math.min(this.numFrames - 1, Math.round(Number(i) || 0)));
      this.time = f / this.fps;
      this.applyFrame();
    }
    step(k) { this.pause(); this.setFrame(this.frame + k); }
    play() {
      if (this.frame >= this.numFrames - 1) this.setFrame(0);
      this.playing = true; this.lastTick = null; this.updateControls();
    }
    pause() { this.playing = false; this.updateControls(); }
    toggle() { if (this.playing) this.pause(); else this.play(); }
    setSpeed(s) {
      const v = Number(s);
      if (!(v > 0)) return;
      this.speed = v;
      this.updateControls();
    }
    setLayout(mode) {
      this.layout = mode === "overlay" ? "overlay" : "side";
      this.dirty = true;
      this.updateLabels();
      this.updateControls();
    }
    setContacts(on) { this.showContacts = !!on; this.dirty = true; this.updateControls(); }
    tick(now) {
      if (this.playing) {
        if (this.lastTick !== null) {
          const duration = this.numFrames / this.fps;
          this.time += (Math.min(now - this.lastTick, 250) / 1000) * this.speed;
          if (this.time >= duration) this.time %= duration; // loop
        }
        this.lastTick = now;
        if (this.frame !== this.shownFrame) this.applyFrame();
      }
      if (this.dirty) this.draw();
    }
    panels() {
      const dpr = this.r.resize();
      const W = this.r.canvas.width, H = this.r.canvas.height;
      if (this.layout === "overlay" || this.seqs.length === 1) {
        return [{ rect: [0, 0, W, H], css: [0, 0, W / dpr, H / dpr],
          items: this.seqs.map((s, i) => ({ seq: s, tint: this.layout === "overlay" ? i : 0 })) }];
      }
      const n = this.seqs.length;
      const cols = n <= 3 ? n : Math.ceil(Math.sqrt(n));
      const rows = Math.ceil(n / cols);
      const out = [];
      for (let i = 0; i < n; i++) {
        const c = i % cols, r = Math.floor(i / cols);
        const x0 = Math.round((c * W) / cols), x1 = Math.round(((c + 1) * W) / cols);
        const y0 = Math.round((r * H) / rows), y1 = Math.round(((r + 1) * H) / rows);
        const gap = c > 0 ? Math.round(2 * dpr) : 0;
        out.push({ rect: [x0 + gap, y0, x1 - x0 - gap, y1 - y0],
          css: [(x0 + gap) / dpr, y0 / dpr, (x1 - x0 - gap) / dpr, (y1 - y0) / dpr],
          items: [{ seq: this.seqs[i], tint: 0 }] });
      }
      return out;
    }
    draw() {
      const gl = this.r.gl;
      const panels = this.panels();
      gl.disable(gl.SCISSOR_TEST);
      gl.clearColor(0.87, 0.89, 0.92, 1);
      gl.clear(gl.COLOR_BUFFER_BIT);
      for (const p of panels) this.r.drawPanel(p.rect, this.camera, p.items, this.showContacts);
      this.layoutLabels(panels);
      this.dirty = false;
      this.shownFrame = this.frame;
      this.drawCount++;
    }
    // ---------------------------------------------------------------- DOM
    bindUI() {
      const $ = (id) => document.getElementById(id);
      this.ui = { play: $("play"), scrubber: $("scrubber"), counter: $("frame-counter"),
        speed: $("speed"), contacts: $("contacts"), overlay: $("overlay"),
        overlayCtl: $("overlay-ctl"), labels: $("labels"), summary: $("summary") };
      const ui = this.ui;
      ui.scrubber.max = String(this.numFrames - 1);
      ui.play.addEventListener("click", () => { this.toggle(); ui.play.blur(); });
      ui.scrubber.addEventListener("input", () => {
        const value = ui.scrubber.value; // read first: pause() re-syncs the slider
        this.pause();
        this.setFrame(value);
      });
      ui.speed.addEventListener("change", () => { this.setSpeed(ui.speed.value); ui.speed.blur(); });
      ui.contacts.addEventListener("change", () => this.setContacts(ui.contacts.checked));
      ui.overlay.addEventListener("change", () => this.setLayout(ui.overlay.checked ? "overlay" : "side"));
      ui.overlayCtl.hidden = this.seqs.length < 2;
      document.getElementById("reset-view").addEventListener("click", (e) => { this.resetCamera(); e.target.blur(); });
      const n = this.seqs.length;
      const dur = (this.numFrames / this.fps).toFixed(1);
      ui.summary.textContent = `${n} sequence${n > 1 ? "s" : ""} · ${this.numFrames} frames · ${this.fps} fps · ${dur} s`;
      document.addEventListener("keydown", (e) => this.onKey(e));
      this.bindMouse();
      window.addEventListener("resize", () => { this.dirty = true; });
      this.updateLabels();
      this.updateControls();
    }
    onKey(e) {
      const tag = e.target && e.target.tagName;
      if (tag === "SELECT" || tag === "TEXTAREA" || (tag === "INPUT" && e.target.type === "text")) return;
      if (e.key === " " || e.code === "Space") { e.preventDefault(); this.toggle(); }
      else if (e.key === "ArrowRight") { e.preventDefault(); this.step(e.shiftKey ? 10 : 1); }
      else if (e.key === "ArrowLeft") { e.preventDefault(); this.step(e.shiftKey ? -10 : -1); }
      else if (e.key === "Home") { e.preventDefault(); this.pause(); this.setFrame(0); }
      else if (e.key === "End") { e.preventDefault(); this.pause(); this.setFrame(this.numFrames - 1); }
    }
    bindMouse() {
      const cv = this.r.canvas;
      let drag = null;
      cv.addEventListener("contextmenu", (e) => e.preventDefault());
      cv.addEventListener("pointerdown", (e) => {
        drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.button === 1 || e.shiftKey };
        cv.setPointerCapture(e.pointerId);
        cv.classList.add("dragging");
        cv.focus();
      });
      cv.addEventListener("pointermove", (e) => {
        if (!drag) return;
        const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
        drag.x = e.clientX; drag.y = e.clientY;
        if (drag.pan) this.camera.pan(dx, dy, cv.clientHeight / (this.layout === "side" && this.seqs.length > 3 ? 2 : 1));
        else this.camera.rotate(dx, dy);
        this.dirty = true;
      });
      const end = () => { drag = null; cv.classList.remove("dragging"); };
      cv.addEventListener("pointerup", end);
      cv.addEventListener("pointercancel", end);
      cv.addEventListener("wheel", (e) => {
        e.preventDefault();
        this.camera.zoom(Math.exp(Math.max(-100, Math.min(100, e.deltaY)) * 0.0015));
        this.dirty = true;
      }, { passive: false });
      cv.addEventListener("dblclick", () => this.resetCamera());
    }
    updateLabels() {
      const box = this.ui && this.ui.labels;
      if (!box) return;
      box.textContent = "";
      const make = (seq, withSwatch) => {
        const row = document.createElement("div");
        row.className = withSwatch ? "legend-row" : "";
        const name = document.createElement("div");
        name.className = "name";
        if (withSwatch) {
          const sw = document.createElement("span");
          sw.className = "swatch";
          const c = COLORS.skin[seq.index % COLORS.skin.length];
          sw.style.background = `rgb(${c.map((v) => Math.round(v * 255)).join(",")})`;
          name.appendChild(sw);
        }
        if (seq.role !== "sequence") {
          const badge = document.createElement("span");
          badge.className = "role role-" + seq.role;
          badge.textContent = seq.role === "ground_truth" ? "GT" : "gen";
          name.appendChild(badge);
        }
        name.appendChild(document.createTextNode(seq.label));
        row.appendChild(name);
        const first = (k) => (Array.isArray(seq.texts[k]) && seq.texts[k].length ? seq.texts[k][0] : "");
        const prompt = first("simple") || first("detailed") || first("grasp");
        if (prompt) {
          const p = document.createElement("div");
          p.className = "prompt";
          p.textContent = "\u201c" + prompt + "\u201d";
          row.appendChild(p);
        }
        const detail = first("detailed");
        if (detail && detail !== prompt) {
          const d = document.createElement("div");
          d.className = "detail";
          d.textContent = detail;
          row.appendChild(d);
        }
        const tags = [seq.objectName, seq.labels.action, seq.labels.active_hands && seq.labels.active_hands + " hand" + (seq.labels.active_hands === "both" ? "s" : "")]
          .filter((x) => typeof x === "string" && x);
        if (tags.length) {
          const t = document.createElement("div");
          t.className = "tags";
          t.textContent = tags.join(" · ");
          row.appendChild(t);
        }
        return row;
      };
      const overlay = this.layout === "overlay" && this.seqs.length > 1;
      const groups = overlay ? [this.seqs] : this.seqs.map((s) => [s]);
      this.labelEls = groups.map((group) => {
        const el = document.createElement("div");
        el.className = "panel-label";
        for (const s of group) el.appendChild(make(s, overlay));
        box.appendChild(el);
        return el;
      });
      this.dirty = true;
    }
    layoutLabels(panels) {
      if (!this.labelEls) return;
      this.labelEls.forEach((el, i) => {
        const p = panels[Math.min(i, panels.length - 1)];
        el.style.left = p.css[0] + 10 + "px";
        el.style.top = p.css[1] + 10 + "px";
        el.style.maxWidth = Math.max(140, p.css[2] - 20) + "px";
      });
    }
    updateControls() {
      const ui = this.ui;
      if (!ui) return;
      const f = this.frame;
      ui.scrubber.value = String(f);
      ui.counter.textContent = `${f + 1} / ${this.numFrames}`;
      ui.play.innerHTML = this.playing ? "&#10074;&#10074;" : "&#9654;";
      ui.play.setAttribute("aria-label", this.playing ? "Pause" : "Play");
      const sv = String(this.speed);
      if ([...ui.speed.options].some((o) => o.value === sv)) ui.speed.value = sv;
      ui.contacts.checked = this.showContacts;
      ui.overlay.checked = this.layout === "overlay";
    }
    state() {
      return {
        ready: true, frame: this.frame, numFrames: this.numFrames, fps: this.fps,
        time: this.time, playing: this.playing, speed: this.speed, layout: this.layout,
        contacts: this.showContacts, drawCount: this.drawCount, webgl: this.r.webgl,
        renderer: this.r.rendererName,
        camera: { azimuth: this.camera.az, elevation: this.camera.el, distance: this.camera.dist,
          target: this.camera.target.slice() },
        sequences: this.seqs.map((s) => ({
          label: s.label, role: s.role, frame: s.frame, numFrames: s.T, fps: s.fps,
          hands: s.hands.map((h) => h.side),
          contactVertices: s.hands.reduce((a, h) => a + h.contactCount, 0),
        })),
      };
    }
  }

  // ------------------------------------------------------------------ boot + public API
  let viewer = null;
  let resolveReady, rejectReady;
  const ready = new Promise((res, rej) => { resolveReady = res; rejectReady = rej; });
  ready.catch(() => {});
  const need = () => { if (!viewer) throw new Error("viewer not ready"); return viewer; };
  window.hoisynthViewer = {
    ready,
    setFrame: (i) => { const v = need(); v.pause(); v.setFrame(i); return v.frame; },
    step: (k) => { need().step(k === undefined ? 1 : k); return viewer.frame; },
    play: () => need().play(),
    pause: () => need().pause(),
    toggle: () => need().toggle(),
    setSpeed: (s) => need().setSpeed(s),
    setLayout: (m) => need().setLayout(m),
    setContacts: (on) => need().setContacts(on),
    setCamera: (c) => {
      const v = need();
      if (c.azimuth !== undefined) v.camera.az = c.azimuth;
      if (c.elevation !== undefined) v.camera.el = c.elevation;
      if (c.distance !== undefined) v.camera.dist = c.distance;
      if (c.target !== undefined) v.camera.target = c.target.slice();
      v.dirty = true;
    },
    resetCamera: () => need().resetCamera(),
    state: () => (viewer ? viewer.state() : { ready: false, error: document.body.dataset.error || null }),
    /** [x, y, z] of hand vertex `index` of sequence `seq` (display order), side, frame. */
    handVertex: (seq, side, frame, index) => {
      const s = need().seqs[seq];
      const h = s.hands.find((x) => x.side === side);
      const o = (frame * h.V + index) * 3;
      return [h.verts[o], h.verts[o + 1], h.verts[o + 2]];
    },
    /** Number of hand vertices of sequence `seq` flagged in contact at its frame `frame`. */
    contactCount: (seq, frame) => {
      const s = need().seqs[seq];
      let n = 0;
      for (const h of s.hands) {
        for (let v = 0; v < h.V; v++) n += (h.contactBits[frame * h.nb + (v >> 3)] >> (v & 7)) & 1;
      }
      return n;
    },
    speeds: SPEEDS.slice(),
  };

  function showError(err) {
    const msg = document.getElementById("message");
    const text = "Cannot show the motion: " + (err && err.message ? err.message : String(err));
    msg.textContent = text;
    msg.hidden = false;
    document.body.dataset.error = text;
    rejectReady(new Error(text));
  }

  async function boot() {
    const el = document.getElementById("hoisynth-payload");
    if (!el) throw new Error("the page has no payload");
    let payload;
    if (el.dataset.src) {
      const resp = await fetch(el.dataset.src, { cache: "no-store" });
      if (!resp.ok) throw new Error("could not load " + el.dataset.src + " (" + resp.status + ")");
      payload = await resp.json();
    } else {
      payload = JSON.parse(el.textContent);
    }
    if (payload.format !== "hoisynth-viewer") throw new Error("not a hoisynth viewer payload");
    const renderer = new Renderer(document.getElementById("view"));
    const v = new Viewer(payload, renderer);
    await v.load();
    v.bindUI();
    viewer = v;
    const loop = (now) => {
      try { v.tick(now); } catch (e) { showError(e); return; }
      requestAnimationFrame(loop);
    };
    v.draw();
    requestAnimationFrame(loop);
    document.body.dataset.ready = "1";
    resolveReady(v.state());
  }

  if (document.readyState === "loading") {
    document.addEventListener("DOMContentLoaded", () => boot().catch(showError));
  } else {
    boot().catch(showError);
  }
})();
