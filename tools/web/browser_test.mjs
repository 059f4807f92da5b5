// Loads a citytile build in CesiumJS in headless Chromium (Debian's, driven by playwright-core):
// waits until every tile is loaded, fails if a tile failed or nothing of the city is drawn,
// saves a screenshot and prints a JSON summary (with `load_seconds`, page open to all tiles loaded).
//   node tools/web/browser_test.mjs http://127.0.0.1:PORT/ screenshot.png [checks.json]
// With `checks.json` (see `view_checks.mjs`), it then looks from each of its views, saves a
// screenshot of each and adds the pixel checks' figures to the summary under `views`.
import { chromium } from "playwright-core";
import { mkdtempSync, readFileSync, rmSync } from "node:fs";
import { viewChecks } from "./view_checks.mjs";
import { tmpdir } from "node:os";
import { join } from "node:path";

const [url, shot, checksFile] = process.argv.slice(2);
const exe = process.env.CHROMIUM ?? "/usr/bin/chromium";
const profile = mkdtempSync(join(tmpdir(), "citytile-chromium-"));
// A fresh profile (playwright passes it as --user-data-dir).
const browser = await chromium.launchPersistentContext(profile, {
  executablePath: exe,
  headless: true,
  viewport: { width: 1024, height: 768 },
  args: [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
  ],
});
const out = { url, ready: false, failed: 0, loaded: 0, error: null, city_pixels: 0, requests_failed: [] };
try {
  const page = await browser.newPage();
  page.on("requestfailed", (r) => out.requests_failed.push(r.url()));
  page.on("response", (r) => { if (r.status() >= 400) out.requests_failed.push(`${r.status()} ${r.url()}`); });
  page.on("pageerror", (e) => { out.error = out.error ?? String(e); });
  const start = Date.now();
  await page.goto(url, { waitUntil: "load" });
  await page.waitForFunction(
    () => window.citytile && (window.citytile.ready || window.citytile.error || window.citytile.failed > 0),
    null, { timeout: 480000, polling: 500 });
  // From opening the page to every tile loaded (to compare the weight of two builds).
  out.load_seconds = (Date.now() - start) / 1000;
  // A few more frames so the last tiles are drawn.
  await page.waitForTimeout(1500);
  Object.assign(out, await page.evaluate(() => ({ ...window.citytile })));
  // Pixels that are neither the background nor the bare globe: the city.
  out.city_pixels = await page.evaluate(() => {
    const src = window.viewer.scene.canvas;
    const c = document.createElement("canvas");
    c.width = src.width; c.height = src.height;
    const g = c.getContext("2d");
    g.drawImage(src, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    const near = (i, r, gg, b) => Math.abs(d[i] - r) + Math.abs(d[i + 1] - gg) + Math.abs(d[i + 2] - b) < 40;
    let n = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (!near(i, 0x0b, 0x10, 0x16) && !near(i, 0x1d, 0x2b, 0x3a) && !(d[i] < 60 && d[i + 1] < 70 && d[i + 2] < 90)) n++;
    }
    return n / (d.length / 4);
  });
  // Software WebGL on a busy 2-core machine can take longer per frame than a screenshot
  // waits for one: stop the render loop on the last frame drawn, then capture it.
  await page.evaluate(() => { window.viewer.useDefaultRenderLoop = false; window.viewer.render(); });
  if (shot) await page.screenshot({ path: shot, timeout: 120000 });
  if (checksFile) out.views = await viewChecks(page, JSON.parse(readFileSync(checksFile, "utf8")));
} catch (e) {
  out.error = out.error ?? String(e);
} finally {
  await browser.close();
  rmSync(profile, { recursive: true, force: true });
}
console.log(JSON.stringify(out));
