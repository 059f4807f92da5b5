// Pixel checks of a citytile build loaded in CesiumJS (used by browser_test.mjs): for each view
// of `checks.views`, a screenshot as a person sees it, then two renders through a custom shader
// that computes, per fragment, its place in the tileset's local frame (working CRS axes, metres,
// from the frame origin; `root.transform` maps it to ECEF):
// - below the floor: fragments lower than `checks.floor` (per cell, the lowest data point near it,
//   less a margin) are painted magenta: panels or needles hanging below the data, such as a
//   skirt on the region's edge. The same render with the floor raised by `raise` metres must
//   flag the ground (the check can see what it looks for).
// - seam lines: the shading of the normals alone (one fixed light, no colour), with fragments
//   within `band` metres of a tile border (`checks.grid`) coded by side in the green channel and
//   of a control line (half a tile from the borders) in the blue channel; the mean shading jump
//   between pixel pairs straddling the borders is compared with the jump across the control
//   lines. The same render with a 0.12 step added on one side of every border must show it.
// checks = { views: [{ name, heading, pitch, range, sse, shot }], band, raise,
//            floor: { x0, y0, cell, width, height, z0, step, cells: [−1 | steps above z0] },
//            grid: { x0, y0, size } }

const SHADER = `
float floorAt(vec2 xy) {
  vec2 c = floor((xy - u_floorBox.xy) / u_floorBox.z);
  if (c.x < 0.0 || c.y < 0.0 || c.x >= u_floorSize.x || c.y >= u_floorSize.y) return -1.0e9;
  vec4 t = texture(u_floor, (c + 0.5) / u_floorSize.xy);
  if (t.b < 0.5) return -1.0e9;
  return (floor(t.r * 255.0 + 0.5) * 256.0 + floor(t.g * 255.0 + 0.5)) * u_floorSize.z + u_floorBox.w;
}
// 0 away from the lines at x0 + k·size and y0 + k·size; 0.25/0.5 on the low/high side of an x
// line, 0.75/1.0 of a y line (within u_band; corners, where both are near, count as neither).
float sideCode(vec2 xy, vec2 origin) {
  vec2 d = xy - origin;
  d -= u_grid.z * floor(d / u_grid.z + 0.5);
  bool nx = abs(d.x) < u_band, ny = abs(d.y) < u_band;
  if (nx && !ny) return d.x < 0.0 ? 0.25 : 0.5;
  if (ny && !nx) return d.y < 0.0 ? 0.75 : 1.0;
  return 0.0;
}
void fragmentMain(FragmentInput fsInput, inout czm_modelMaterial material) {
  vec3 p = (u_eyeToLocal * vec4(fsInput.attributes.positionEC, 1.0)).xyz;
  if (u_mode < 0.5) {
    material.diffuse = p.z < floorAt(p.xy) + u_raise ? vec3(1.0, 0.0, 1.0) : vec3(0.5);
    return;
  }
  vec3 n = normalize(mat3(u_eyeToLocal) * fsInput.attributes.normalEC);
  float g = 0.1 + 0.75 * clamp(dot(n, normalize(vec3(0.35, 0.25, 0.9))), 0.0, 1.0);
  float border = sideCode(p.xy, u_grid.xy);
  if (u_mode > 1.5 && (border == 0.5 || border == 1.0)) g += 0.12;
  material.diffuse = vec3(g, border, sideCode(p.xy, u_grid.xy + 0.5 * u_grid.z + 0.37));
}`;

export async function viewChecks(page, checks) {
  await page.evaluate(install, { checks, shaderText: SHADER });
  const out = [];
  for (const v of checks.views) {
    const settled = await page.evaluate((v) => window.citytileChecks.look(v), v);
    await page.screenshot({ path: v.shot, timeout: 120000 });
    out.push({ ...settled, ...(await page.evaluate((v) => window.citytileChecks.check(v), v)) });
  }
  return out;
}

// In the page: window.citytileChecks.look(view) streams the view's tiles, check(view) measures.
function install(arg) {
  const { checks, shaderText } = arg;
  const viewer = window.viewer, tileset = window.tileset, scene = viewer.scene;
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  let frames = 0, renderError = null;
  scene.postRender.addEventListener(() => { frames += 1; });
  // A shader that fails to compile stops CesiumJS's rendering: the checks must not read
  // the last good frame as theirs.
  scene.rethrowRenderErrors = true;
  scene.renderError.addEventListener((_, e) => { renderError = renderError ?? String(e); });
  // Streams the tiles this camera wants, then freezes the render loop; says how long that took
  // and whether every tile it wanted had loaded (else it gave up after 300 s).
  const settle = async () => {
    viewer.useDefaultRenderLoop = true;
    const start = frames, t0 = Date.now();
    while (frames < start + 3 && Date.now() - t0 < 60000) await sleep(100);
    if (frames < start + 3) throw new Error("CesiumJS stopped rendering");
    while (!tileset.tilesLoaded && Date.now() - t0 < 300000) await sleep(250);
    const settled = { settle_seconds: (Date.now() - t0) / 1000, tiles_loaded: tileset.tilesLoaded };
    await sleep(1000);
    viewer.useDefaultRenderLoop = false;
    return settled;
  };
  const grab = () => {
    viewer.render();
    const src = scene.canvas;
    const c = document.createElement("canvas");
    c.width = src.width; c.height = src.height;
    const g = c.getContext("2d");
    g.drawImage(src, 0, 0);
    return { w: c.width, h: c.height, d: g.getImageData(0, 0, c.width, c.height).data };
  };
  const f = checks.floor;
  const bytes = new Uint8Array(f.width * f.height * 4);
  f.cells.forEach((v, i) => {
    if (v >= 0) { bytes[4 * i] = v >> 8; bytes[4 * i + 1] = v & 255; bytes[4 * i + 2] = 255; }
    bytes[4 * i + 3] = 255;
  });
  const eyeToLocal = () => Cesium.Matrix4.multiply(
    Cesium.Matrix4.inverse(tileset.root.computedTransform, new Cesium.Matrix4()),
    viewer.camera.inverseViewMatrix, new Cesium.Matrix4());
  const U = Cesium.UniformType;
  const shader = new Cesium.CustomShader({
    lightingModel: Cesium.LightingModel.UNLIT,
    uniforms: {
      u_eyeToLocal: { type: U.MAT4, value: Cesium.Matrix4.clone(Cesium.Matrix4.IDENTITY) },
      u_floor: {
        type: U.SAMPLER_2D,
        value: new Cesium.TextureUniform({
          typedArray: bytes, width: f.width, height: f.height, repeat: false,
          minificationFilter: Cesium.TextureMinificationFilter.NEAREST,
          magnificationFilter: Cesium.TextureMagnificationFilter.NEAREST,
        }),
      },
      u_floorBox: { type: U.VEC4, value: new Cesium.Cartesian4(f.x0, f.y0, f.cell, f.z0) },
      u_floorSize: { type: U.VEC3, value: new Cesium.Cartesian3(f.width, f.height, f.step) },
      u_grid: { type: U.VEC3, value: new Cesium.Cartesian3(checks.grid.x0, checks.grid.y0, checks.grid.size) },
      u_band: { type: U.FLOAT, value: checks.band },
      u_mode: { type: U.FLOAT, value: 0 },
      u_raise: { type: U.FLOAT, value: 0 },
    },
    fragmentShaderText: shaderText,
  });
  scene.preRender.addEventListener(() => shader.setUniform("u_eyeToLocal", eyeToLocal()));
  // Unlit output is linear → sRGB (pow 1/2.2): the five side codes' levels in the frame.
  const levels = [0, 0.25, 0.5, 0.75, 1].map((v) => Math.round(255 * Math.pow(v, 1 / 2.2)));
  const code = (v) => {
    const k = levels.findIndex((l) => Math.abs(v - l) <= 12);
    return k < 0 ? -1 : k;
  };
  const near = (d, i, r, g, b) => Math.abs(d[i] - r) + Math.abs(d[i + 1] - g) + Math.abs(d[i + 2] - b) < 40;
  // Mean |Δ shading| over pixel pairs straddling a line: from each low-side pixel (code 1 or 3)
  // of `channel`, the nearest high-side pixel (2 or 4) of the city within 6 px along a row or
  // a column.
  const jumps = (img, mask, channel) => {
    const { w, h, d } = img;
    let n = 0, sum = 0;
    for (let y = 0; y < h; y++) for (let x = 0; x < w; x++) {
      const i = y * w + x;
      if (!mask[i]) continue;
      const c = code(d[4 * i + channel]);
      if (c !== 1 && c !== 3) continue;
      let best = null;
      for (let s = 1; s <= 6 && best === null; s++) {
        for (const [dx, dy] of [[s, 0], [-s, 0], [0, s], [0, -s]]) {
          const xx = x + dx, yy = y + dy;
          if (xx < 0 || yy < 0 || xx >= w || yy >= h) continue;
          const j = yy * w + xx;
          if (mask[j] && code(d[4 * j + channel]) === c + 1) { best = j; break; }
        }
      }
      if (best !== null) { n += 1; sum += Math.abs(d[4 * i] - d[4 * best]); }
    }
    return { pairs: n, jump: n ? sum / n : null };
  };
  const look = async (v) => {
    tileset.customShader = undefined;
    scene.globe.show = true;
    scene.fog.enabled = true;
    tileset.maximumScreenSpaceError = v.sse;
    const s = tileset.boundingSphere;
    viewer.camera.viewBoundingSphere(s, new Cesium.HeadingPitchRange(v.heading, v.pitch, s.radius * v.range));
    viewer.camera.lookAtTransform(Cesium.Matrix4.IDENTITY);
    const settled = await settle();
    viewer.render();
    return settled;
  };
  const check = (v) => {
    // No globe (nothing hides what hangs below), no fog (exact colours).
    scene.globe.show = false;
    scene.fog.enabled = false;
    tileset.customShader = shader;
    for (let k = 0; k < 3; k++) viewer.render();
    if (renderError) throw new Error(`the check shader does not render: ${renderError}`);
    const r = { name: v.name };
    const flagged = (raise) => {
      shader.setUniform("u_raise", raise);
      const { d } = grab();
      let city = 0, low = 0;
      const mask = new Uint8Array(d.length / 4);
      for (let i = 0; i < d.length; i += 4) {
        const m = near(d, i, 255, 0, 255);
        if (m || near(d, i, levels[2], levels[2], levels[2])) { city += 1; mask[i / 4] = 1; }
        if (m) low += 1;
      }
      return { city, low, mask };
    };
    shader.setUniform("u_mode", 0);
    const a = flagged(0);
    r.city_pixels = a.city / a.mask.length;
    r.below_floor = a.city ? a.low / a.city : null;
    const b = flagged(checks.raise);
    r.below_floor_raised = b.city ? b.low / b.city : null;
    shader.setUniform("u_mode", 1);
    const img = grab();
    r.seam = jumps(img, a.mask, 1);
    r.control = jumps(img, a.mask, 2);
    shader.setUniform("u_mode", 2);
    r.seam_added = jumps(grab(), a.mask, 1);
    tileset.customShader = undefined;
    scene.globe.show = true;
    scene.fog.enabled = true;
    return r;
  };
  window.citytileChecks = { look, check };
}
