// test_viewer.mjs (ctest browser.viewer): the web RTI viewer page that
// `facture rti` writes beside each web RTI (worker/web/rti-viewer.html),
// in Debian's chromium driven by playwright-core.
//
// For the HSH and the PTM-LRGB web RTI of the real capture
// FCT_DATA_DIR/rti-loewenkopf-240 it checks that
//  1. the page loads the RTI and draws it (WebGL, software rendering);
//  2. moving the light changes the canvas (mean change > 8 levels of 255),
//     both through the page's API and by dragging the mouse;
//  3. at a given light the canvas matches `facture relight` of the same
//     web RTI at that light: mean absolute difference <= 1.0 level and 99 %
//     of the values within 3 levels (float32 GPU vs double CPU evaluation,
//     the browser's own JPEG decoder, and 8-bit rounding of both; a
//     flipped row order, a swapped axis or a wrong plane gives tens of
//     levels).  Measured on the real capture: mean 0.000, max 0 levels for
//     both RTIs (swiftshader and the CPU round to the same bytes);
//  4. opened from disk (file://), the page asks for the files and renders
//     the picked info.json and planes the same way.
// Uses a small virtual painting (`facture synth`) when the real capture is
// absent.  Skips (exit 77, saying why) when chromium or node_modules are.
// Environment (set by ctest): FCT_BIN, FCT_SRC, FCT_DATA_DIR.
import { execFileSync } from "node:child_process";
import fs from "node:fs";
import http from "node:http";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";

const here = path.dirname(fileURLToPath(import.meta.url));
const skip = (why) => { console.log("SKIP: " + why); process.exit(77); };
const CHROMIUM = process.env.FCT_CHROMIUM || "/usr/bin/chromium";
if (!fs.existsSync(CHROMIUM)) skip(CHROMIUM + " is absent (apt-get install chromium; ops/install-deps.sh does)");
let chromium;
try {
  ({ chromium } = await import(path.join(here, "node_modules/playwright-core/index.mjs")));
} catch (e) {
  skip("playwright-core is not installed in tests/browser (run: cd tests/browser && npm install)");
}
const bin = process.env.FCT_BIN;
const facture = bin ? path.join(bin, "facture") : null;
if (!facture || !fs.existsSync(facture)) skip("FCT_BIN/facture not found (run through ctest)");
const data = path.join(process.env.FCT_DATA_DIR || path.join(here, "../../../shared/data"), "rti-loewenkopf-240");
const haveReal = fs.existsSync(path.join(data, "dirs.lp"));

let failures = 0;
const check = (ok, msg) => { if (!ok) { failures++; console.error("FAIL: " + msg); } else console.log("ok: " + msg); };

const work = fs.mkdtempSync(path.join(os.tmpdir(), "fct-browser-"));
const out = path.join(work, "out");
if (haveReal) {
  // the real capture (240 lights, 64x43)
  execFileSync(facture, ["rti", path.join(data, "jpg"), "--lp", path.join(data, "dirs.lp"), "--no-flat",
                         "--out", out, "--web-quality", "95"], { stdio: "inherit" });
} else {
  // no real data here: a small virtual painting instead
  console.log("note: " + data + " is absent; using a virtual painting");
  const cap = path.join(work, "cap");
  execFileSync(facture, ["synth", cap, "--tiles", "1x1", "--tile-size", "96x64", "--quiet", "--no-ir"],
               { stdio: "inherit" });
  execFileSync(facture, ["rti", path.join(cap, "tiles", "r00_c00"), "--out", out, "--web-quality", "95"],
               { stdio: "inherit" });
}

const types = { ".html": "text/html", ".json": "application/json", ".jpg": "image/jpeg", ".png": "image/png" };
const server = http.createServer((req, res) => {
  const p = path.join(out, decodeURIComponent(new URL(req.url, "http://x").pathname));
  if (!p.startsWith(out) || !fs.existsSync(p) || fs.statSync(p).isDirectory()) { res.writeHead(404); res.end(); return; }
  res.writeHead(200, { "content-type": types[path.extname(p)] || "application/octet-stream" });
  fs.createReadStream(p).pipe(res);
});
await new Promise((r) => server.listen(0, "127.0.0.1", r));
const base = "http://127.0.0.1:" + server.address().port;

// a fresh profile in the scratch folder (playwright passes it as --user-data-dir)
const browser = await chromium.launchPersistentContext(path.join(work, "profile"), {
  executablePath: CHROMIUM,
  headless: true,
  args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
});

// Pixels of the viewer's canvas (top row first, RGBA bytes).
async function canvasPixels(page) {
  return page.evaluate(() => {
    const c = document.getElementById("c"), t = document.createElement("canvas");
    t.width = c.width; t.height = c.height;
    const g = t.getContext("2d");
    g.drawImage(c, 0, 0);
    return Array.from(g.getImageData(0, 0, c.width, c.height).data);
  });
}
async function imagePixels(page, url) {
  return page.evaluate(async (u) => {
    const im = new Image();
    im.src = u;
    await im.decode();
    const t = document.createElement("canvas");
    t.width = im.width; t.height = im.height;
    const g = t.getContext("2d", { colorSpace: "srgb" });
    g.drawImage(im, 0, 0);
    return Array.from(g.getImageData(0, 0, im.width, im.height).data);
  }, url);
}
function compare(a, b) {
  let sum = 0, n = 0, within = 0, max = 0;
  for (let i = 0; i < a.length; i++) {
    if (i % 4 === 3) continue; // alpha
    const d = Math.abs(a[i] - b[i]);
    sum += d; n++; if (d <= 3) within++; if (d > max) max = d;
  }
  return { mean: sum / n, within: within / n, max };
}

try {
  for (const rti of ["web-hsh", "web-ptm"]) {
    const page = await browser.newPage();
    const logs = [];
    page.on("console", (m) => logs.push(m.text()));
    page.on("pageerror", (e) => logs.push(String(e)));
    await page.goto(base + "/" + rti + "/index.html");
    try {
      await page.evaluate(() => window.fctViewer.ready);
    } catch (e) {
      check(false, rti + ": viewer did not load: " + e + " " + logs.join(" | ") +
            " " + (await page.textContent("#err")));
      continue;
    }
    const size = await page.evaluate(() => [document.getElementById("c").width, document.getElementById("c").height]);
    const info = JSON.parse(fs.readFileSync(path.join(out, rti, "info.json"), "utf8"));
    check(size[0] === info.width && size[1] === info.height, rti + ": canvas is the RTI's size (" + size + ")");
    const L1 = [0.0, 0.7, 0.714], L2 = [0.7, -0.3, 0.648];
    await page.evaluate((l) => window.fctViewer.setLight(...l), L1);
    const p1 = await canvasPixels(page);
    await page.evaluate((l) => window.fctViewer.setLight(...l), L2);
    const p2 = await canvasPixels(page);
    const moved = compare(p1, p2);
    check(moved.mean > 8, rti + ": moving the light changes the canvas (mean change " + moved.mean.toFixed(1) + " levels)");
    // facture relight at L2, the same web RTI
    const png = path.join(out, rti + "-relight.png");
    execFileSync(facture, ["relight", path.join(out, rti), "--light", L2.join(","), "--out", png]);
    const ref = await imagePixels(page, base + "/" + rti + "-relight.png");
    const m = compare(p2, ref);
    console.log(rti + ": canvas vs facture relight: mean " + m.mean.toFixed(3) + ", within 3 levels " +
                (100 * m.within).toFixed(2) + " %, max " + m.max);
    check(m.mean <= 1.0 && m.within >= 0.99, rti + ": canvas matches facture relight at the light");
    // dragging: press at the right edge, middle height -> light from the right
    const box = await page.locator("#c").boundingBox();
    await page.mouse.move(box.x + box.width * 0.5, box.y + box.height * 0.5);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width * 0.9, box.y + box.height * 0.5, { steps: 4 });
    await page.mouse.up();
    const l = await page.evaluate(() => window.fctViewer.light());
    check(l[0] > 0.7 && Math.abs(l[1]) < 0.05, rti + ": dragging to the right puts the light at +x (" + l.map((x) => x.toFixed(2)) + ")");
    const p3 = await canvasPixels(page);
    check(compare(p2, p3).mean > 3, rti + ": the canvas follows the drag");
    await page.close();
  }
  // 4. opened from disk (file://): the page asks for the files; picking
  // info.json and the planes gives the same picture as over HTTP
  {
    const page = await browser.newPage();
    const dir = path.join(out, "web-hsh");
    await page.goto("file://" + path.join(dir, "index.html"));
    await page.waitForSelector("#files", { state: "attached" });
    const files = fs.readdirSync(dir).filter((f) => f === "info.json" || f.endsWith(".jpg"));
    await page.setInputFiles("#files", files.map((f) => path.join(dir, f)));
    let loaded = true;
    try {
      await page.evaluate(() => window.fctViewer.ready);
    } catch (e) {
      loaded = false;
      check(false, "file://: viewer did not load: " + e + " " + (await page.textContent("#err")));
    }
    if (loaded) {
      const L = [0.7, -0.3, 0.648];
      await page.evaluate((l) => window.fctViewer.setLight(...l), L);
      const p = await canvasPixels(page);
      const png = path.join(out, "file-relight.png");
      execFileSync(facture, ["relight", dir, "--light", L.join(","), "--out", png]);
      const ref = await imagePixels(page, "data:image/png;base64," + fs.readFileSync(png).toString("base64"));
      const m = compare(p, ref);
      check(m.mean <= 1.0 && m.within >= 0.99, "file://: picked files render as facture relight (mean " +
            m.mean.toFixed(3) + ")");
    }
    await page.close();
  }
} finally {
  await browser.close();
  server.close();
  fs.rmSync(work, { recursive: true, force: true });
}
if (failures) { console.error(failures + " check(s) failed"); process.exit(1); }
console.log("all browser checks passed");
