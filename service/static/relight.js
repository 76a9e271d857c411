// terrashade relight.js: relight terrain in the browser from SH transfer and horizon tiles (WebGL2).
//
// No dependencies; an ES module the service serves at /static/terrashade/relight.js.
//
//   import { Relighter, loadTile, DayLights } from "/static/terrashade/relight.js";
//   const r = new Relighter(canvas, { transfer: layoutT, horizon: layoutH });  // layouts: TileJSON "terrashade"
//   r.addTile("12/692/1588", await loadTile(transferUrl), await loadTile(horizonUrl));
//   r.setLight(await (await fetch("/layers/sierra/light?datetime=...")).json());
//   r.draw([{ key: "12/692/1588", x: 0, y: 0, w: 256, h: 256 }]);  // canvas pixels, y down
//
// Per pixel, exactly the server's shaded product (service/jobs/lighting.py LIGHT_CONVENTIONS):
//   8-bit sRGB = srgb(2^exposure · albedo · (Σ_i L_i T_i + E_sun · s_vis · max(n·s, 0)))
// with s_vis the visible part of the sun's disc above the horizon in the sun's azimuth (a straight
// horizon across the disc: 1 − (acos d − d √(1 − d²)) / π, d = (elevation − horizon) / radius).
// The tile layouts (cells of 3 channels, codes 1…2^bits − 1, 0 = no data) are tiles/packed.py's.

export const VERSION = "1";

const VERT = `#version 300 es
in vec2 aCorner;              // 0..1 quad corner
uniform vec4 uRect;           // x0, y0, x1, y1 in clip space
out vec2 vUv;
void main() {
  vUv = aCorner;
  gl_Position = vec4(mix(uRect.xy, uRect.zw, aCorner), 0.0, 1.0);
}`;

const FRAG = `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2DArray;
in vec2 vUv;
out vec4 outColor;
uniform sampler2DArray uT;    // decoded transfer, RGBA32F: layers 0-3 = T0..T15, layer 4 = (n_e, n_n, valid, 0)
uniform sampler2DArray uH;    // decoded horizons, RGBA16F at half size: layer k/4, component k%4 = direction k
uniform int uSize;            // tile pixels
uniform vec3 uSH[16];         // RGB SH radiance of the sky
uniform vec3 uSunDir;         // towards the sun: east, north, up
uniform vec3 uSunIrr;         // RGB, 0 when there is no directional sun
uniform float uSunEl;         // degrees
uniform float uSunRad;        // disc angular radius, degrees
uniform vec2 uHLayer;         // layers of the two directions around the sun's azimuth
uniform vec4 uHPick0;         // one-hot component of the first direction
uniform vec4 uHPick1;         // ... of the second
uniform float uHMix;          // weight of the second direction
uniform float uGain;          // 2^exposure · albedo
uniform vec4 uSrc;            // sub-rectangle of the tile drawn: u0, v0, u1, v1 (0..1, v down)

vec3 srgb(vec3 x) {
  x = clamp(x, 0.0, 1.0);
  return mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, x));
}

void main() {
  vec2 uv = mix(uSrc.xy, uSrc.zw, vUv);
  ivec2 p = clamp(ivec2(floor(uv * float(uSize))), ivec2(0), ivec2(uSize - 1));
  vec4 nv = texelFetch(uT, ivec3(p, 4), 0);
  if (nv.z < 0.5) { outColor = vec4(0.0); return; }       // no data: transparent
  vec4 t0 = texelFetch(uT, ivec3(p, 0), 0), t1 = texelFetch(uT, ivec3(p, 1), 0);
  vec4 t2 = texelFetch(uT, ivec3(p, 2), 0), t3 = texelFetch(uT, ivec3(p, 3), 0);
  vec3 irr = uSH[0] * t0.x + uSH[1] * t0.y + uSH[2] * t0.z + uSH[3] * t0.w
           + uSH[4] * t1.x + uSH[5] * t1.y + uSH[6] * t1.z + uSH[7] * t1.w
           + uSH[8] * t2.x + uSH[9] * t2.y + uSH[10] * t2.z + uSH[11] * t2.w
           + uSH[12] * t3.x + uSH[13] * t3.y + uSH[14] * t3.z + uSH[15] * t3.w;
  vec3 n = vec3(nv.xy, sqrt(max(0.0, 1.0 - dot(nv.xy, nv.xy))));
  float cosi = max(dot(n, uSunDir), 0.0);
  if (cosi > 0.0 && uSunIrr != vec3(0.0)) {
    vec2 hc = (vec2(p) + 0.5) / float(uSize);      // the half-size texture's bilinear tap, as the reference
    float h0 = dot(texture(uH, vec3(hc, uHLayer.x)), uHPick0);
    float h1 = dot(texture(uH, vec3(hc, uHLayer.y)), uHPick1);
    float d = clamp((uSunEl - mix(h0, h1, uHMix)) / uSunRad, -1.0, 1.0);
    irr += uSunIrr * (cosi * (1.0 - (acos(d) - d * sqrt(1.0 - d * d)) * 0.3183098861837907));
  }
  outColor = vec4(srgb(uGain * irr), 1.0);
}`;

function compile(gl, type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(`relight.js: ${gl.getShaderInfoLog(s)}`);
  return s;
}

/** Fetch a packed tile and decode it exactly (no colour conversion, no premultiplication). */
export async function loadTile(url, init = {}) {
  const r = await fetch(url, init);
  if (!r.ok) {
    const e = new Error(`relight.js: ${url}: HTTP ${r.status}`);
    e.status = r.status;
    throw e;
  }
  return createImageBitmap(await r.blob(), { premultiplyAlpha: "none", colorSpaceConversion: "none" });
}

/** Interpolate two light documents (the sun's direction is renormalized). */
export function lerpLight(a, b, t) {
  const mix = (x, y) => x + (y - x) * t;
  const sh = a.sh.map((row, c) => row.map((v, i) => mix(v, b.sh[c][i])));
  const dir = a.sun.direction.map((v, i) => mix(v, b.sun.direction[i]));
  const len = Math.hypot(...dir) || 1;
  const unit = dir.map((v) => v / len);
  const el = (Math.asin(Math.max(-1, Math.min(1, unit[2]))) * 180) / Math.PI;
  const az = ((Math.atan2(unit[0], unit[1]) * 180) / Math.PI + 360) % 360;
  const sun = { ...a.sun, direction: unit, elevation_deg: el, azimuth_deg: az, azimuth_true_deg: az,
                angular_radius_deg: mix(a.sun.angular_radius_deg, b.sun.angular_radius_deg),
                irradiance: a.sun.irradiance.map((v, i) => mix(v, b.sun.irradiance[i])) };
  return { ...a, sh, sun };
}

/** A day of lights (GET /layers/{layer}/light?date=…): the light at any local solar time, no request. */
export class DayLights {
  constructor(doc) { this.doc = doc; this.lights = doc.lights; this.step = doc.step_minutes; }
  /** The light at ``minutes`` of local mean solar time (0…1440), between the day's samples. */
  at(minutes) {
    const n = this.lights.length - 1;
    const f = Math.max(0, Math.min(n, minutes / this.step));
    const i = Math.min(n - 1, Math.floor(f));
    const l = lerpLight(this.lights[i], this.lights[i + 1], f - i);
    return { ...this.doc, ...l, lights: undefined };
  }
  /** UTC instant of a local solar time (an ISO string). */
  utc(minutes) {
    const t0 = Date.parse(this.lights[0].utc);
    return new Date(t0 + minutes * 60000).toISOString().replace(".000Z", "Z");
  }
}

/** WebGL2 relighting of packed transfer + horizon tiles into a canvas. */
export class Relighter {
  /**
   * @param canvas an HTMLCanvasElement or OffscreenCanvas (a WebGL2 context is made), or a WebGL2RenderingContext
   * @param layouts { transfer, horizon }: the tiles/packed.py layouts (TileJSON member "terrashade".layout)
   */
  constructor(canvas, layouts) {
    const gl = canvas.getContext ? canvas.getContext("webgl2", { premultipliedAlpha: false, antialias: false,
                                                              preserveDrawingBuffer: true }) : canvas;
    if (!gl) throw new Error("relight.js: WebGL2 is not available");
    this.gl = gl;
    this.canvas = gl.canvas;
    this.tiles = new Map();
    this.setLayouts(layouts);
    const prog = gl.createProgram();
    gl.attachShader(prog, compile(gl, gl.VERTEX_SHADER, VERT));
    gl.attachShader(prog, compile(gl, gl.FRAGMENT_SHADER, FRAG));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(`relight.js: ${gl.getProgramInfoLog(prog)}`);
    this.prog = prog;
    this.loc = {};
    for (const n of ["uT", "uH", "uSize", "uSH", "uSunDir", "uSunIrr", "uSunEl", "uSunRad", "uHLayer", "uHPick0",
                     "uHPick1", "uHMix", "uGain", "uRect", "uSrc"]) {
      this.loc[n] = gl.getUniformLocation(prog, n);
    }
    this.vao = gl.createVertexArray();
    gl.bindVertexArray(this.vao);
    const buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([0, 0, 1, 0, 0, 1, 1, 1]), gl.STATIC_DRAW);
    const a = gl.getAttribLocation(prog, "aCorner");
    gl.enableVertexAttribArray(a);
    gl.vertexAttribPointer(a, 2, gl.FLOAT, false, 0, 0);
    gl.bindVertexArray(null);
    this.light = null;
  }

  setLayouts({ transfer, horizon }) {
    if (transfer.product !== "transfer" || horizon.product !== "horizon") throw new Error("relight.js: layouts");
    this.layouts = { transfer, horizon };
    this.size = transfer.tile_size;
    this.directions = horizon.channels.length;
  }

  _codes(bitmap, layout) {
    if (bitmap.width !== layout.width || bitmap.height !== layout.height) {
      throw new Error(`relight.js: a ${layout.product} tile must be ${layout.width} x ${layout.height}, ` +
                      `got ${bitmap.width} x ${bitmap.height}`);
    }
    if (!this._scratch) this._scratch = new OffscreenCanvas(1, 1).getContext("2d", { willReadFrequently: true });
    const c = this._scratch;
    c.canvas.width = bitmap.width;
    c.canvas.height = bitmap.height;
    c.drawImage(bitmap, 0, 0);
    return c.getImageData(0, 0, bitmap.width, bitmap.height, { colorSpace: "srgb" }).data;  // opaque: exact
  }

  // channel ch of a packed image's RGBA bytes into out[(layer * n + pixel) * 4 + comp], decoded
  _decode(px, layout, ch, out, layer, comp, nodataValue) {
    const cell = layout.cell, cols = layout.columns, W = layout.width, k = Math.floor(ch / 3), rgb = ch % 3;
    const ox = (k % cols) * cell, oy = Math.floor(k / cols) * cell, n = cell * cell;
    const { offset, scale } = layout.channels[ch];
    for (let y = 0; y < cell; y++) {
      let src = ((oy + y) * W + ox) * 4 + rgb, dst = (layer * n + y * cell) * 4 + comp;
      for (let x = 0; x < cell; x++, src += 4, dst += 4) {
        const q = px[src];
        out[dst] = q ? offset + scale * q : nodataValue;
      }
    }
  }

  _array(data, size, layers, internal, type) {
    const gl = this.gl, tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, tex);
    gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
    gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
    gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, internal, size, size, layers, 0, gl.RGBA, type, data);
    const filter = internal === gl.RGBA32F ? gl.NEAREST : gl.LINEAR;
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MIN_FILTER, filter);
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MAG_FILTER, filter);
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    return tex;
  }

  /** Decode a tile's transfer and horizon images (ImageBitmaps from loadTile) into float textures
   *  (once per tile: a relight then reads 5 texels and 2 filtered taps per pixel); the bitmaps may be closed after. */
  addTile(key, transfer, horizon) {
    const T = this.layouts.transfer, H = this.layouts.horizon, gl = this.gl;
    const tp = this._codes(transfer, T), s = T.cell, n = s * s;
    const tf = new Float32Array(5 * n * 4);
    for (let ch = 0; ch < 18; ch++) this._decode(tp, T, ch, tf, ch < 16 ? ch >> 2 : 4, ch < 16 ? ch & 3 : ch - 16, 0);
    this._valid(tp, T, tf, n);
    const hp = this._codes(horizon, H), hs = H.cell, layers = Math.ceil(this.directions / 4);
    const hf = new Float32Array(layers * hs * hs * 4);
    for (let k = 0; k < this.directions; k++) this._decode(hp, H, k, hf, k >> 2, k & 3, -90);
    this.removeTile(key);
    this.tiles.set(key, { t: this._array(tf, s, 5, gl.RGBA32F, gl.FLOAT),
                          h: this._array(hf, hs, layers, gl.RGBA16F, gl.FLOAT) });
  }

  // layer 4's third component: 1 where the pixel has data (T0's code is not 0)
  _valid(px, layout, out, n) {
    const cell = layout.cell, W = layout.width;
    for (let y = 0; y < cell; y++) {
      for (let x = 0; x < cell; x++) out[(4 * n + y * cell + x) * 4 + 2] = px[(y * W + x) * 4] ? 1 : 0;
    }
  }

  hasTile(key) { return this.tiles.has(key); }

  removeTile(key) {
    const t = this.tiles.get(key);
    if (!t) return;
    this.gl.deleteTexture(t.t);
    this.gl.deleteTexture(t.h);
    this.tiles.delete(key);
  }

  /** The light: a document of GET /layers/{layer}/light (or DayLights.at). */
  setLight(light) { this.light = light; }

  /** Clear and draw tiles ``[{key, x, y, w, h, src?}]`` at canvas pixels (y down); ``src`` = [u0, v0, u1, v1]. */
  draw(items, { clear = true } = {}) {
    const gl = this.gl, L = this.loc, light = this.light;
    if (!light) throw new Error("relight.js: setLight first");
    gl.viewport(0, 0, gl.drawingBufferWidth, gl.drawingBufferHeight);
    if (clear) { gl.clearColor(0, 0, 0, 0); gl.clear(gl.COLOR_BUFFER_BIT); }
    gl.useProgram(this.prog);
    gl.bindVertexArray(this.vao);
    gl.uniform1i(L.uT, 0);
    gl.uniform1i(L.uH, 1);
    gl.uniform1i(L.uSize, this.size);
    const sh = new Float32Array(48);
    for (let i = 0; i < 16; i++) for (let c = 0; c < 3; c++) sh[3 * i + c] = light.sh[c][i];
    gl.uniform3fv(L.uSH, sh);
    const sun = light.sun;
    gl.uniform3fv(L.uSunDir, sun.direction);
    gl.uniform3fv(L.uSunIrr, sun.mode === "directional" ? sun.irradiance : [0, 0, 0]);
    gl.uniform1f(L.uSunEl, sun.elevation_deg);
    gl.uniform1f(L.uSunRad, sun.angular_radius_deg);
    const D = this.directions, f = ((((sun.azimuth_deg % 360) + 360) % 360) / 360) * D;
    const k0 = Math.floor(f) % D, k1 = (k0 + 1) % D, pick = (k) => [0, 1, 2, 3].map((c) => (c === (k & 3) ? 1 : 0));
    gl.uniform2f(L.uHLayer, k0 >> 2, k1 >> 2);
    gl.uniform4fv(L.uHPick0, pick(k0));
    gl.uniform4fv(L.uHPick1, pick(k1));
    gl.uniform1f(L.uHMix, f - Math.floor(f));
    gl.uniform1f(L.uGain, 2 ** (light.exposure || 0) * light.albedo);
    const W = gl.drawingBufferWidth, Hh = gl.drawingBufferHeight;
    let drawn = 0;
    for (const it of items) {
      const t = this.tiles.get(it.key);
      if (!t) continue;
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D_ARRAY, t.t);
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D_ARRAY, t.h);
      const x0 = (it.x / W) * 2 - 1, x1 = ((it.x + it.w) / W) * 2 - 1;
      const y0 = 1 - (it.y / Hh) * 2, y1 = 1 - ((it.y + it.h) / Hh) * 2;
      gl.uniform4f(L.uRect, x0, y0, x1, y1);
      gl.uniform4fv(L.uSrc, it.src || [0, 0, 1, 1]);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
      drawn += 1;
    }
    gl.bindVertexArray(null);
    return drawn;
  }
}
