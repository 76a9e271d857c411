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
// horizon across the disc: 1 − (acos d − d √(1 − d²)) / π, d = (elevation − horizon) / radius),
// times Π (1 − cover) over the layer's spheres (GET /layers/{layer}/spheres: each sphere a disc of
// angular radius asin(r / dist) at angle γ from the sun; a tile given its DEM tile gets them).
// The tile layouts (cells of 3 channels, codes 1…2^bits − 1, 0 = no data) are tiles/packed.py's;
// the numpy reference of this file is tiles/packed.py:relight_reference.

export const VERSION = "2";
export const SPHERES_PER_ROW = 256;   // sphere texture width (spheres in the sun's way of one tile: any number)

const VERT = `#version 300 es
in vec2 aCorner;              // 0..1 quad corner
uniform vec4 uRect;           // x0, y0, x1, y1 in clip space
out vec2 vUv;
void main() {
  vUv = aCorner;
  gl_Position = vec4(mix(uRect.xy, uRect.zw, aCorner), 0.0, 1.0);
}`;

const FRAG = `#version 300 es
#define SPHERES_PER_ROW ${SPHERES_PER_ROW}
precision highp float;
precision highp int;
precision highp sampler2D;
precision highp sampler2DArray;
in vec2 vUv;
out vec4 outColor;
uniform sampler2DArray uT;    // transfer codes, RGBA8 layers: layer j = codes of T(4j)..T(4j+3)
uniform sampler2D uN;         // RGBA8: n_e code, n_n code, 1 where the pixel has data
uniform sampler2DArray uH;    // horizons, RG16F at half size: layer k = (direction k, direction k + 1), degrees
uniform int uSize;            // tile pixels
uniform vec3 uA[16];          // per frame: sky radiance × code scale of each coefficient (RGB)
uniform vec3 uB;              // per frame: Σ sky radiance × code offset (RGB)
uniform vec4 uNDec;           // n_e, n_n: offset, offset, scale, scale (codes as unorm × 255)
uniform vec3 uSunDir;         // towards the sun: east, north, up
uniform vec3 uSunIrr;         // RGB, 0 when there is no directional sun
uniform float uSunEl;         // degrees
uniform float uSunRad;        // disc angular radius, degrees
uniform float uHLayer;        // the direction just before the sun's azimuth
uniform float uHMix;          // where the azimuth lies towards the next direction
uniform float uGain;          // 2^exposure · albedo
uniform vec4 uSrc;            // sub-rectangle of the tile drawn: u0, v0, u1, v1 (0..1, v down)
uniform sampler2D uZ;         // R32F heights, metres (the tile's DEM), when spheres are drawn
uniform sampler2D uF;         // RG32F, one texel a row: east spacing dx (m), northing y of the row (m)
uniform sampler2D uS;         // RGBA32F spheres x, y, z, r in the tile's frame (metres)
uniform int uNS;              // spheres to test (0: none)
uniform float uSunRadR;       // disc angular radius, radians

// part of the sun's disc (radius r) a disc of radius b at angle d covers (flat; tiles/packed.py:_disc_overlap)
float overlap(float d, float r, float b) {
  if (d >= b + r) return 0.0;
  if (d <= abs(b - r)) return b >= r ? 1.0 : (b / r) * (b / r);
  float c1 = clamp((d * d + r * r - b * b) / (2.0 * d * r), -1.0, 1.0);
  float c2 = clamp((d * d + b * b - r * r) / (2.0 * d * b), -1.0, 1.0);
  float k = sqrt(max((-d + r + b) * (d + r - b) * (d - r + b) * (d + r + b), 0.0));
  return (r * r * acos(c1) + b * b * acos(c2) - 0.5 * k) / (3.141592653589793 * r * r);
}

vec3 srgb(vec3 x) {
  x = clamp(x, 0.0, 1.0);
  return mix(12.92 * x, 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, x));
}

void main() {
  vec2 uv = mix(uSrc.xy, uSrc.zw, vUv);
  ivec2 p = clamp(ivec2(floor(uv * float(uSize))), ivec2(0), ivec2(uSize - 1));
  vec4 nq = texelFetch(uN, p, 0);
  if (nq.b < 0.5) { outColor = vec4(0.0); return; }       // no data: transparent
  vec4 q0 = texelFetch(uT, ivec3(p, 0), 0), q1 = texelFetch(uT, ivec3(p, 1), 0);
  vec4 q2 = texelFetch(uT, ivec3(p, 2), 0), q3 = texelFetch(uT, ivec3(p, 3), 0);
  vec3 irr = uB + uA[0] * q0.x + uA[1] * q0.y + uA[2] * q0.z + uA[3] * q0.w
           + uA[4] * q1.x + uA[5] * q1.y + uA[6] * q1.z + uA[7] * q1.w
           + uA[8] * q2.x + uA[9] * q2.y + uA[10] * q2.z + uA[11] * q2.w
           + uA[12] * q3.x + uA[13] * q3.y + uA[14] * q3.z + uA[15] * q3.w;
  irr = max(irr, 0.0);   // the sky's light is never negative (order 4 rings): the server's clamp
  vec2 ne = uNDec.xy + uNDec.zw * floor(nq.rg * 255.0 + 0.5);
  float cosi = max(dot(vec3(ne, sqrt(max(0.0, 1.0 - dot(ne, ne)))), uSunDir), 0.0);
  if (cosi > 0.0 && uSunIrr != vec3(0.0)) {
    vec2 h = texture(uH, vec3((vec2(p) + 0.5) / float(uSize), uHLayer)).rg;   // bilinear, as the reference
    float d = clamp((uSunEl - mix(h.x, h.y, uHMix)) / uSunRad, -1.0, 1.0);
    float v = 1.0 - (acos(d) - d * sqrt(1.0 - d * d)) * 0.3183098861837907;
    if (uNS > 0 && v > 0.0) {   // the spheres' sun shadows, from the pixel's own centre on the DEM
      vec2 f = texelFetch(uF, ivec2(p.y, 0), 0).rg;
      vec3 P = vec3((float(p.x) - 0.5 * float(uSize - 1)) * f.x, f.y, texelFetch(uZ, p, 0).r);
      for (int i = 0; i < uNS; i++) {
        vec4 s = texelFetch(uS, ivec2(i % SPHERES_PER_ROW, i / SPHERES_PER_ROW), 0);
        vec3 q = s.xyz - P;
        float dist = length(q);
        if (dist <= s.w) { v = 0.0; break; }
        v *= 1.0 - overlap(atan(length(cross(q, uSunDir)), dot(q, uSunDir)), uSunRadR, asin(s.w / dist));
      }
    }
    irr += uSunIrr * (cosi * v);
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
    e.retryAfter = Number(r.headers.get("Retry-After")) || null;   // seconds (a 503 of a busy server)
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

// Web Mercator on WGS84, as tiles/grid.py: a tile's frame (TileFrame) in metres east and north
const EARTH_A = 6378137.0, E2 = 0.0066943799901413165, ORIGIN = Math.PI * EARTH_A;

/** Tile z/x/y's frame (tiles/grid.py TileFrame.for_tile): per row the east spacing ``dx`` between
 *  pixel centres (along the parallel) and the northing ``ys`` of the row from the centre row (meridian arcs). */
export function tileFrame(z, x, y, size) {
  const n = size * 2 ** z, res = (2 * ORIGIN) / n, row0 = y * size, col0 = x * size;
  const lat = (r) => 2 * Math.atan(Math.exp((ORIGIN - (r + 0.5) * res) / EARTH_A)) - Math.PI / 2;
  const w = (p) => 1 - E2 * Math.sin(p) ** 2;
  const dx = new Float64Array(size), dy = new Float64Array(size), ys = new Float64Array(size);
  for (let i = 0; i < size; i++) {
    const r = Math.min(Math.max(row0 + i, 0), n - 1), p = lat(r), q = lat(r + 1 < n ? r + 1 : r - 1);
    dx[i] = (EARTH_A / Math.sqrt(w(p))) * Math.cos(p) * ((2 * Math.PI) / n);
    dy[i] = ((EARTH_A * (1 - E2)) / w(0.5 * (p + q)) ** 1.5) * Math.abs(p - q);
  }
  for (let i = 1; i < size; i++) ys[i] = ys[i - 1] - dy[i - 1];
  const mid = 0.5 * (ys[0] + ys[size - 1]);
  for (let i = 0; i < size; i++) ys[i] -= mid;
  return { z, size, row0, col0, n, res, dx, ys };
}

// a per-row array at a fractional row, linear past the tile (tiles/grid.py TileFrame._row_interp)
function rowInterp(a, row) {
  const m = a.length - 1;
  if (row <= 0) return a[0] + row * (a[1] - a[0]);
  if (row >= m) return a[m] + (row - m) * (a[m] - a[m - 1]);
  const i = Math.floor(row), t = row - i;
  return a[i] + (a[i + 1] - a[i]) * t;
}

/** ``[x, y, z]`` metres of a point (degrees, metres) in a tile's frame (tiles/grid.py TileFrame.to_local). */
export function toLocal(f, lon, lat, h) {
  const my = EARTH_A * Math.log(Math.tan(Math.PI / 4 + (lat * Math.PI) / 360));
  const width = f.n, mid = f.col0 + 0.5 * f.size;
  let gc = ((lon + 180) * f.n) / 360;
  gc += width * Math.round((mid - gc) / width);
  const row = (ORIGIN - my) / f.res - 0.5 - f.row0, col = gc - 0.5 - f.col0;
  return [(col - 0.5 * (f.size - 1)) * rowInterp(f.dx, row), rowInterp(f.ys, row), h];
}

/** Indices of spheres (``local``: x, y, z, r per sphere in a tile's frame) whose sun shadow can fall on
 *  the tile, heights ``gmin…gmax``: its centre's shadow sweeps a segment away from the sun over those
 *  heights and the sun's disc, the shadow within r / sin e of it (service/jobs/shadows.py, conservative). */
export function shadowing(local, f, gmin, gmax, sun) {
  const rs = sun.angular_radius_deg, rad = Math.PI / 180, out = [];
  const lo = Math.max(sun.elevation_deg - rs, 0.01) * rad, hi = Math.min(sun.elevation_deg + rs, 89.9) * rad;
  const ux = -Math.sin(sun.azimuth_deg * rad), uy = -Math.cos(sun.azimuth_deg * rad);
  const hx = 0.5 * f.size * Math.max(f.dx[0], f.dx[f.size - 1]);
  const top = f.ys[0] + 0.5 * (f.ys[0] - f.ys[1]);
  const bottom = f.ys[f.size - 1] - 0.5 * (f.ys[f.size - 2] - f.ys[f.size - 1]);
  for (let i = 0; 4 * i < local.length; i++) {
    const x = local[4 * i], y = local[4 * i + 1], h = local[4 * i + 2], r = local[4 * i + 3];
    if (sun.elevation_deg - rs > 0 && h + r <= gmin) continue;
    const d0 = Math.max(h - r - gmax, 0) / Math.tan(hi), d1 = Math.max(h + r - gmin, 0) / Math.tan(lo);
    const pad = (r / Math.sin(lo) + d1 * (Math.tan(1.1 * rs * rad) + 0.02) + 50) * 1.02;
    if (segmentHitsBox(x + ux * d0, y + uy * d0, x + ux * d1, y + uy * d1, -hx - pad, bottom - pad, hx + pad, top + pad)) out.push(i);
  }
  return out;
}

function segmentHitsBox(x0, y0, x1, y1, minx, miny, maxx, maxy) {   // Liang–Barsky
  const dx = x1 - x0, dy = y1 - y0;
  let a = 0, b = 1;
  for (const [p, q] of [[-dx, x0 - minx], [dx, maxx - x0], [-dy, y0 - miny], [dy, maxy - y0]]) {
    if (p === 0) { if (q < 0) return false; continue; }
    const t = q / p;
    if (p < 0) a = Math.max(a, t); else b = Math.min(b, t);
  }
  return a <= b;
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
    for (const n of ["uT", "uN", "uH", "uSize", "uA", "uB", "uNDec", "uSunDir", "uSunIrr", "uSunEl", "uSunRad",
                     "uHLayer", "uHMix", "uGain", "uRect", "uSrc", "uZ", "uF", "uS", "uNS", "uSunRadR"]) {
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
    this.spheres = null;     // Float64Array lon, lat, height_m, radius_m per sphere
    this.spheresKey = null;
    this.sphereRows = 0;
    this.sphTex = null;
    this.none = {     // bound where a tile has no DEM (no sphere is drawn there)
      z: this._texture(gl.TEXTURE_2D, gl.R32F, gl.RED, gl.FLOAT, 1, 1, 1, new Float32Array(1), gl.NEAREST),
      f: this._texture(gl.TEXTURE_2D, gl.RG32F, gl.RG, gl.FLOAT, 1, 1, 1, new Float32Array(2), gl.NEAREST),
    };
    this._sphereRows(1);
  }

  _sphereRows(rows) {   // the sphere texture, grown to hold ``rows`` rows of SPHERES_PER_ROW
    if (rows <= this.sphereRows) return;
    const gl = this.gl;
    if (this.sphTex) gl.deleteTexture(this.sphTex);
    gl.activeTexture(gl.TEXTURE5);   // (its unit: made while drawing, it must not take another sampler's)
    this.sphereRows = rows;
    this.sphTex = this._texture(gl.TEXTURE_2D, gl.RGBA32F, gl.RGBA, gl.FLOAT, SPHERES_PER_ROW, rows, 1,
                                new Float32Array(SPHERES_PER_ROW * rows * 4), gl.NEAREST);
  }

  /** The layer's spheres: a document of GET /layers/{layer}/spheres (``spheres``: [lon, lat, height_m,
   *  radius_m] each), or null. Tiles given their DEM (addTile's ``dem``) then show the spheres' sun shadows. */
  setSpheres(doc) {
    const rows = doc && doc.spheres ? doc.spheres : [];
    this.spheres = rows.length ? Float64Array.from(rows.flat()) : null;
    this.spheresKey = doc ? `${doc.version}/${rows.length}` : null;
  }

  setLayouts({ transfer, horizon }) {
    if (transfer.product !== "transfer" || horizon.product !== "horizon" || horizon.tile_size !== transfer.tile_size
        || horizon.cell * 2 !== transfer.cell || transfer.channels.length !== 18) {
      throw new Error("relight.js: a transfer and a horizon layout of one tile size (tiles/packed.py)");
    }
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

  // the codes of channel ch of a packed image's RGBA bytes, row by row: (i, q) for each pixel i
  _channel(px, layout, ch, fn) {
    const cell = layout.cell, cols = layout.columns, W = layout.width, k = Math.floor(ch / 3), rgb = ch % 3;
    const ox = (k % cols) * cell, oy = Math.floor(k / cols) * cell;
    for (let y = 0; y < cell; y++) {
      let src = ((oy + y) * W + ox) * 4 + rgb;
      for (let x = 0; x < cell; x++, src += 4) fn(y * cell + x, px[src]);
    }
  }

  _texture(target, internal, format, type, w, h, layers, data, filter) {
    const gl = this.gl, tex = gl.createTexture();
    gl.bindTexture(target, tex);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
    gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
    if (target === gl.TEXTURE_2D_ARRAY) gl.texImage3D(target, 0, internal, w, h, layers, 0, format, type, data);
    else gl.texImage2D(target, 0, internal, w, h, 0, format, type, data);
    gl.texParameteri(target, gl.TEXTURE_MIN_FILTER, filter);
    gl.texParameteri(target, gl.TEXTURE_MAG_FILTER, filter);
    gl.texParameteri(target, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(target, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    return tex;
  }

  /** Unpack a tile's transfer and horizon images (ImageBitmaps from loadTile) into textures, once per tile:
   *  a relight then reads 5 RGBA8 texels (the 16 codes, the normal; SwiftShader's fastest texels, faster there
   *  than one RGBA32UI texel of all 16) and one filtered tap of the two horizons around the sun's azimuth (RG16F
   *  layers) per pixel. The bitmaps may be closed after. */
  addTile(key, transfer, horizon, { tile = null, dem = null } = {}) {
    const T = this.layouts.transfer, H = this.layouts.horizon, gl = this.gl, D = this.directions;
    const tp = this._codes(transfer, T), s = T.cell, n = s * s;
    const tq = new Uint8Array(n * 16), nq = new Uint8Array(n * 4);
    for (let ch = 0; ch < 16; ch++) this._channel(tp, T, ch, (i, q) => { tq[((ch >> 2) * n + i) * 4 + (ch & 3)] = q; });
    for (let ch = 16; ch < 18; ch++) this._channel(tp, T, ch, (i, q) => { nq[i * 4 + ch - 16] = q; });
    this._channel(tp, T, 0, (i, q) => { nq[i * 4 + 2] = q ? 255 : 0; });
    const hp = this._codes(horizon, H), hs = H.cell, m = hs * hs, hf = new Float32Array(D * m * 2);
    const { offset, scale } = H.channels[0];
    for (let k = 0; k < D; k++) {
      const prev = (k + D - 1) % D;       // direction k is layer k's first and layer k - 1's second
      this._channel(hp, H, k, (i, q) => {
        const v = q ? offset + scale * q : -90;
        hf[(k * m + i) * 2] = v;
        hf[(prev * m + i) * 2 + 1] = v;
      });
    }
    const entry = {
      t: this._texture(gl.TEXTURE_2D_ARRAY, gl.RGBA8, gl.RGBA, gl.UNSIGNED_BYTE, s, s, 4, tq, gl.NEAREST),
      n: this._texture(gl.TEXTURE_2D, gl.RGBA8, gl.RGBA, gl.UNSIGNED_BYTE, s, s, 1, nq, gl.NEAREST),
      h: this._texture(gl.TEXTURE_2D_ARRAY, gl.RG16F, gl.RG, gl.FLOAT, hs, hs, D, hf, gl.LINEAR),
    };
    if (dem && tile) Object.assign(entry, this._heights(dem, tile));
    this.removeTile(key);
    this.tiles.set(key, entry);
  }

  // a DEM tile (Terrain-RGB, "mapbox": h = −10000 + (R·65536 + G·256 + B)·0.1) as heights and the tile's frame
  _heights(dem, [z, x, y]) {
    const s = this.size, gl = this.gl;
    const px = this._codes(dem, { product: "dem", width: s, height: s }), h = new Float32Array(s * s);
    let gmin = Infinity, gmax = -Infinity;
    for (let i = 0; i < s * s; i++) {
      const v = -10000 + (px[4 * i] * 65536 + px[4 * i + 1] * 256 + px[4 * i + 2]) * 0.1;
      h[i] = v; gmin = Math.min(gmin, v); gmax = Math.max(gmax, v);
    }
    const frame = tileFrame(z, x, y, s), fr = new Float32Array(2 * s);
    for (let i = 0; i < s; i++) { fr[2 * i] = frame.dx[i]; fr[2 * i + 1] = frame.ys[i]; }
    return { frame, gmin, gmax, local: null, localKey: null,
             z: this._texture(gl.TEXTURE_2D, gl.R32F, gl.RED, gl.FLOAT, s, s, 1, h, gl.NEAREST),
             f: this._texture(gl.TEXTURE_2D, gl.RG32F, gl.RG, gl.FLOAT, s, 1, 1, fr, gl.NEAREST) };
  }

  // the spheres that can shadow a tile under the sun, uploaded in its frame: how many
  _spheresOf(t, sun) {
    if (!this.spheres || !t.frame) return 0;
    if (t.localKey !== this.spheresKey) {
      const a = this.spheres, out = new Float64Array(a.length);
      for (let i = 0; i < a.length; i += 4) {
        const [px, py, pz] = toLocal(t.frame, a[i], a[i + 1], a[i + 2]);
        out[i] = px; out[i + 1] = py; out[i + 2] = pz; out[i + 3] = a[i + 3];
      }
      t.local = out; t.localKey = this.spheresKey;
    }
    const idx = shadowing(t.local, t.frame, t.gmin, t.gmax, sun);
    if (!idx.length) return 0;
    const rows = Math.ceil(idx.length / SPHERES_PER_ROW), buf = new Float32Array(rows * SPHERES_PER_ROW * 4);
    idx.forEach((k, j) => buf.set(t.local.subarray(4 * k, 4 * k + 4), 4 * j));
    this._sphereRows(rows);
    const gl = this.gl;
    gl.activeTexture(gl.TEXTURE5);
    gl.bindTexture(gl.TEXTURE_2D, this.sphTex);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, SPHERES_PER_ROW, rows, gl.RGBA, gl.FLOAT, buf);
    return idx.length;
  }

  hasTile(key) { return this.tiles.has(key); }

  /** GPU bytes of one tile's textures (for a cache budget). */
  get tileBytes() {
    const s = this.size, h = s / 2;
    return s * s * 4 * (5 + (this.spheres ? 1 : 0)) + h * h * this.directions * 4;
  }

  /** Free every texture and the program (the context stays the caller's). */
  dispose() {
    for (const k of [...this.tiles.keys()]) this.removeTile(k);
    for (const tex of [this.none.z, this.none.f, this.sphTex]) this.gl.deleteTexture(tex);
    this.gl.deleteProgram(this.prog);
    this.gl.deleteVertexArray(this.vao);
  }

  removeTile(key) {
    const t = this.tiles.get(key);
    if (!t) return;
    for (const tex of [t.t, t.n, t.h, t.z, t.f]) if (tex) this.gl.deleteTexture(tex);
    this.tiles.delete(key);
  }

  /** The light: a document of GET /layers/{layer}/light (or DayLights.at). */
  setLight(light) { this.light = light; }

  /** Clear and draw tiles ``[{key, x, y, w, h, src?}]`` at canvas pixels (y down); ``src`` = [u0, v0, u1, v1]. */
  draw(items, { clear = true } = {}) {
    const gl = this.gl, L = this.loc, light = this.light;
    if (!light) throw new Error("relight.js: setLight first");
    gl.viewport(0, 0, gl.drawingBufferWidth, gl.drawingBufferHeight);
    for (const cap of [gl.BLEND, gl.DEPTH_TEST, gl.SCISSOR_TEST, gl.STENCIL_TEST, gl.CULL_FACE]) gl.disable(cap);
    if (clear) { gl.clearColor(0, 0, 0, 0); gl.clear(gl.COLOR_BUFFER_BIT); }
    gl.useProgram(this.prog);
    gl.bindVertexArray(this.vao);
    gl.uniform1i(L.uT, 0);
    gl.uniform1i(L.uN, 1);
    gl.uniform1i(L.uH, 2);
    gl.uniform1i(L.uZ, 3);
    gl.uniform1i(L.uF, 4);
    gl.uniform1i(L.uS, 5);
    gl.uniform1i(L.uSize, this.size);
    const ch = this.layouts.transfer.channels, A = new Float32Array(48), B = [0, 0, 0];
    for (let i = 0; i < 16; i++) {      // sky irradiance = Σ L_i (offset_i + scale_i q_i) = B + Σ A_i q_i
      for (let c = 0; c < 3; c++) { A[3 * i + c] = light.sh[c][i] * ch[i].scale * 255; B[c] += light.sh[c][i] * ch[i].offset; }
    }
    gl.uniform3fv(L.uA, A);
    gl.uniform3fv(L.uB, B);
    gl.uniform4f(L.uNDec, ch[16].offset, ch[17].offset, ch[16].scale, ch[17].scale);
    const sun = light.sun;
    gl.uniform3fv(L.uSunDir, sun.direction);
    const on = sun.mode === "directional" && sun.elevation_deg + sun.angular_radius_deg > 0;  // the server's rule
    gl.uniform3fv(L.uSunIrr, on ? sun.irradiance : [0, 0, 0]);
    gl.uniform1f(L.uSunEl, sun.elevation_deg);
    gl.uniform1f(L.uSunRad, sun.angular_radius_deg);
    gl.uniform1f(L.uSunRadR, (sun.angular_radius_deg * Math.PI) / 180);
    const D = this.directions, f = ((((sun.azimuth_deg % 360) + 360) % 360) / 360) * D;
    gl.uniform1f(L.uHLayer, Math.floor(f) % D);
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
      gl.bindTexture(gl.TEXTURE_2D, t.n);
      gl.activeTexture(gl.TEXTURE2);
      gl.bindTexture(gl.TEXTURE_2D_ARRAY, t.h);
      gl.activeTexture(gl.TEXTURE3);
      gl.bindTexture(gl.TEXTURE_2D, t.z || this.none.z);
      gl.activeTexture(gl.TEXTURE4);
      gl.bindTexture(gl.TEXTURE_2D, t.f || this.none.f);
      gl.uniform1i(L.uNS, on ? this._spheresOf(t, sun) : 0);   // (binds the sphere texture on unit 5)
      gl.activeTexture(gl.TEXTURE5);
      gl.bindTexture(gl.TEXTURE_2D, this.sphTex);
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
