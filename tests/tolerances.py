"""Named tolerances, one reason each (compare kernels with references, references with truth)."""

QUAD_EXACT = 1e-12
"""Quadrature of band-limited integrands with enough nodes is exact up to float64 round-off."""

CLOSED_FORM = 1e-12
"""Closed forms (basis table, cap ZH, clamped cosine) against an independent float64 route."""

F32_SH_ALGEBRA = 2e-6
"""float32 kernel product/square vs float64 numpy, relative to max |output|: ~10 ulp of float32."""

F32_SH_EXP = 5e-5
"""float32 kernel sh_exp vs float64 numpy, relative L2 per vector: k squarings amplify f32 rounding."""

F32_BASIS = 2e-6
"""float32 device basis evaluation vs float64 numpy, absolute (|y_i| < 3)."""

EXP_PS2_TERRAIN_MEAN = 0.01
"""Issue 2 / technique §3.6: ps2 vs exp* on terrain-like log vectors at ε = 0.3, mean rel. L2 ≤ 1%."""

EXP_PS2_TERRAIN_MAX = 0.015
"""Worst single terrain-like vector, ps2 vs exp* (study: 0.75% mean; measured worst 1.0% over 200 vectors)."""

EXP_SUM_SMALL = 2e-3
"""exp(a + b) vs exp(a)*exp(b) for ‖a‖, ‖b‖ ≤ 0.5: both sides carry order-4 truncation of this size."""

F32_SLOPE = 5e-5
"""float32 kernel horizon slope vs float64 numpy, absolute (slopes ~0.1–1; metre-scale positions)."""

F32_PRODUCT = 5e-6
"""float32 svf / ao vs float64 numpy, absolute (values in [0, 1])."""

F32_SH_VIS = 2e-5
"""float32 SH visibility vs float64 numpy, absolute (coefficients ≤ √(4π) × |log ε|)."""

EXACT_VS_BILINEAR_RAY_DEG = 0.35
"""Exact sweep vs a bilinear-surface ray march, mean |Δσ| (deg): the two differ only between
sample points (measured 0.21° on sierra, 0.26° on bigtujunga, 0.1–0.2° on synthetic)."""

MULTIRES_MEAN_DEG = 1.0
"""Issue 3: multires vs exact at equal radius, mean |Δσ| ≤ 1.0° (measured 0.42° / 0.56°)."""

MULTIRES_BIAS_DEG = 0.5
"""Issue 3: multires vs exact at equal radius, |mean Δσ| ≤ 0.5° (measured +0.09° / −0.02°)."""

SVF_RMS = 0.005
"""Issue 3: svf vs a 256-azimuth brute force, RMS ≤ 0.005."""

SPHERE_TWO = 0.02
"""2 overlapping fitted spheres vs exact P[v] from ray tests, rel. L2 (technique §5.2: 0.7%)."""

SPHERE_EIGHT = 0.08
"""8 fitted spheres vs exact P[v], rel. L2 (technique §5.2: 4.8%, the order-4 floor is 4.2%)."""

SUN_POSITION_DEG = 0.01
"""Issue 5: solar positions within 0.01° of the reference implementation (NREL SPA test vector and
a second SPA implementation)."""

LH_TABLE_INTERP = 0.004
"""L∗H(n) hemi-octahedral table (64², bilinear) vs the exact L∗H at the normal, relative to the
largest irradiance: measured 0.15 % worst for a CIE clear sky."""

F32_SHADE = 2e-4
"""float32 shading kernel vs float64 reference, relative to the largest radiance (LH table lookup
and exp in float32, measured 2.5e-5 typical)."""

F32_SHADE_SUN_SPHERES = 2e-3
"""float32 kernel with sphere ray tests against the sun's disc: at penumbra pixels the kernel takes a
large sphere's edge as straight across the 0.27° disc (float-safe), the reference the exact lens."""
F32_SUN_POINTS = 5e-3
"""The sun's visible fraction at frame points, float32 kernel against the float64 reference: in the 0.54°
penumbra a slope off by 1e-5 (float32 heights of hundreds of metres over a few metres) moves the fraction
by about 1e-3 (measured: at most 3.8e-3 over 2000 points on hills with a block; 8e-7 on average)."""

COS_LAW = 0.01
"""Issue 5: a flat plane under the sun alone follows cos(incidence) within 1 %."""

SHADING_REAL_DEM_MEAN = 0.05
"""Issue 5: mean relative shading error on the real DEMs for sky plus sun, against exact 256-azimuth
horizons and quadrature over the same band-limited light."""

GROUND_SPACING_CLOSED_FORM = 1e-5
"""Issue 6: GeographicLib geodesic spacing per row vs the closed form res·cosφ·N/a, res·cosφ·M/a
(ecosystem §4: they agree to < 0.1 mm at z ≥ 12); measured 2e-8 at z ≥ 10."""

TILE_SEAM_EXACT = 2e-4
"""Issue 6: svf of tiles shaded one by one vs their mosaic when every window holds all the terrain
(float32 arithmetic on window-relative positions only; measured 6.4e-5 max)."""

TILE_SEAM_SVF_MAX = 0.02
TILE_SEAM_SVF_MEAN = 0.002
"""Issue 6: svf of the demo DEM's z12 tiles shaded one by one vs their 3 x 3 mosaic, 9.6 km halo
(316 px: one ring at z12, the rest from z11): measured max 0.0122, mean 0.0011, border jumps
within 0.0066 of the mosaic's; the difference is the far field's coarser zoom (a 16 km halo,
z12 + z10: max 0.0034, mean 0.0003)."""

NEAR_EQUALS_RAY_ORACLE = 1e-7
"""The exact horizons' near field (each pixel's own ray, closed form per cell) against the independent
ray oracle cut at the same reach (tests/truth.py:ray_march_oracle), float64: round-off of two closed
forms written differently on heights of ~1e3 m (measured 2.3e-8; regular grids, where distances along
the ray are linear)."""

SHARP_ROOF_DEG = 0.5
"""Issue 24: no pixel of a flat roof (or mesa top) may see a horizon above the roof plane by more than
this, in any direction (the truth is at most 0: nothing is higher than the roof)."""

SHARP_MEAN_DEG = 0.1
SHARP_P99_DEG = 1.5
"""Issue 24: exact horizons against the per-pixel ray oracle over every pixel and direction of the sharp
synthetic scenes (1 m grids: turned buildings, a mesa, a cliff, a V valley, a tower), mean and 99th
percentile of |Δσ|. The far field reads the two sweep lines beside the ray, so a ray grazing a wall
more than NEAR_STEPS pixels away can miss by tens of degrees (the max is printed by
tests/benchmarks/bench_accuracy.py); measured in compute/README.md."""

SWEEP_EQUALS_BRUTE_FORCE = 1e-12
"""The hull sweep against the every-point oracle (tests/truth.py:lines_brute_force) on synthetic
fields: the same maximum slope in float64, so round-off only."""

EXACT_VS_RAY_ORACLE_REAL_DEM_DEG = 0.03
"""Issue 24: exact horizons against the per-pixel ray oracle on 96² crops of the real DEMs, mean
|Δσ| over every pixel and direction (measured with 16 directions: sierra 0.0094°, bigtujunga 0.0077°,
pysheds 0.0007°, San Francisco 0.0049°; max 0.4–3.8°)."""

NEVER_ABOVE_THE_ORACLE = 1e-6
NEVER_ABOVE_THE_ORACLE_DEG = 1e-4
"""Issue 24: every sample of the exact horizons is a point of the pixel's own ray, so no horizon exceeds
the oracle's but by round-off: the far samples place the ray through the sweep lines' float32 offsets
(measured 2.4e-8 of slope on a rough synthetic, 4.7e-5° beside the 1 m scenes' walls)."""

SWEEP_EQUALS_BRUTE_FORCE_REAL_DEM = 1e-9
"""The same on the real DEMs with curvature: heights of ~1e3 m and the drop s²/2R evaluated in two
orders differ by more round-off than on the synthetic fields."""

WINDOW_EQUALS_WHOLE = 1e-9
"""A window sweeping the whole raster's lines against the whole raster, where the horizon lies
inside the window: positions relative to a different centre round differently (float64)."""

MULTIRES_F32_HOLE_PIXELS = 0.999
"""Share of pixels where the float32 pixel march must match the reference within F32_SLOPE when the
raster has nodata: beside a hole a float32 sample can land on the other side of its edge (0.1 %)."""

WHITE_FURNACE_F64 = 1e-12
"""Issue 5 white furnace in float64: the LH table's zenith node is exact (compute/README.md)."""

WHITE_FURNACE_F32 = 2e-6
"""The same in the float32 kernel: ~10 ulp of float32 through the table lookup and the dot products."""

RELIGHT_JS_MEAN = 0.02
"""relight.js (WebGL2 float32, half-float horizon taps) vs its float64 numpy reference, mean |Δ| in
8-bit sRGB: rounding of values that fall on a .5 step only."""

RELIGHT_JS_OVER_1 = 1e-3
"""Share of pixels where relight.js and the reference differ by more than 1/255: pixels in the sun's
penumbra, where a half-float horizon tap moves the disc fraction (measured: 2 px in 65 536)."""

RELIT_MEAN = 1.0
"""Issue 15's bar: the client's relit pixels against the server's shaded tile for the same light,
mean |Δ| in 8-bit sRGB (measured 0.45 over 80 lights at 32 directions)."""

RELIT_P99 = 4.0
"""Issue 15's bar, p99 |Δ| in 8-bit sRGB (measured 4 pooled; 9-11 at a 5-10° sun: see README)."""

F32_FAR_SLOPE = 5e-5
"""Issue 16: the far-field kernel's horizon slopes against the float64 reference at 99.9 % of pixels
(float32 positions and heights, as F32_SLOPE)."""
F32_FAR_TIES = 2e-3
"""The rest: where two hull vertices are within float32 round-off of the same slope, the kernel may
take the other one; t is the same at the line point, but its distance w moves the height transfer
``u − h·w`` by (pixel − line height) · Δw (measured 1.5e-4 on a fractal)."""
FAR_FIELD_MEAN_DEG = 0.3
"""Issue 16: tile horizons (near field plus far field from coarser zooms) against exact horizons of
the whole mosaic, mean |Δσ| (the issue's bar; measured 0.010° on the demo DEM's z12 tiles)."""
FAR_FIELD_LIT = 0.995
"""Issue 16: share of pixel-directions where tile and whole-mosaic horizons agree on whether a 2° sun
is up (the issue's bar; measured 99.87 % on the demo DEM's z12 tiles)."""
SPLIT_EQUALS_WHOLE = 1e-6
"""Issue 16: near window + far field against the whole raster's exact horizons on the grid axes
(float64; the window's metric is rebuilt from the whole raster's spacing: measured 1e-7)."""

VIEW_KIND_AGREE = 0.995
"""Issue 17: pixels where the primary kernel and its reference see the same thing (sky, terrain or a
mesh); the rest graze a silhouette within float32 round-off."""
VIEW_F32_T = 1e-3
"""Issue 17: the primary kernel's ray distances against the float64 reference, relative."""
VIEW_F32_RGB = 2e-3
"""Issue 17: a frame of the kernels against the numpy references, relative to its brightest pixel."""
ORTHO_EQUALS_SHADED = 1.0
"""Issue 17's bar: a top-down orthographic frame on the pixel centres against the ``shaded`` product,
mean |Δ| in 8-bit sRGB."""
SPHERE_SHADOW_GROUND = 0.005
"""Issue 17: a sphere's sky shadow on flat ground, frame pixels against ray-traced quadrature, as a share
of the open sky's irradiance, at 4 to 13 m from the foot of a sphere of radius 3 m centred 6 m up
(measured 0.0020 at most over four pixels)."""
SPHERE_SHADOW_FOOT = 0.03
"""Issue 24 (honest numbers): the same within the sphere's radius of its foot, where the order-4 log route
makes the shadow too dark (measured −0.021 at the foot, −0.016 at 1 m, −0.012 at 2 m, −0.006 at 3 m)."""
SPHERE_SHADOW_MESH = 0.05
"""Issue 17: the same on a vertical mesh face (the ratio with and without the sphere; order-4 V about a
horizontal normal: measured 0.032)."""
SKY_SPHERE_CLOSED_FORM = 1e-4
"""Issue 24 D5: svf and ao under one sphere (compute/blockers/sky.py) against √(1 − r²/d²) and 1 − r²/d² at
its foot (the ring quadrature of a cap about the zenith is exact there up to round-off)."""
SKY_SPHERE_BRUTE = 1e-4
"""Issue 24 D5: what one sphere takes from svf or ao, closed form per azimuth against midpoint sampling
of 1500 × 2880 directions with a ray–sphere test each (measured within 4·10⁻⁶ of 3000 × 5760; the
sampling's own error is about 10⁻⁵)."""
SKY_SPHERE_PRODUCT = 1e-4
"""Issue 24 D5: svf/ao products (numpy and OpenCL horizons, float32 output) at a sphere's foot against the
closed forms (the issue's bar: 0.01)."""
