// Opens adamesh serve's browser client (/) in headless Chromium with a fake microphone fed from a WAV
// (Chromium's fake capture flags), takes a screenshot before streaming (closed.png) and one while the streamed
// jawOpen is high (open.png; the page holds the face for it), and prints the page's facts as JSON.
// Usage: node serve-client.mjs URL SPEECH.wav OUT_DIR    (URL: http://HOST:PORT/?token=T)
// Chromium: $CHROMIUM, default /usr/bin/chromium.
import { mkdir } from "node:fs/promises";
import path from "node:path";
import puppeteer from "puppeteer-core";

const [url, wav, outDir] = process.argv.slice(2);
if (!url || !wav || !outDir) {
  console.error("usage: node serve-client.mjs URL SPEECH.wav OUT_DIR");
  process.exit(2);
}
await mkdir(outDir, { recursive: true });
const size = 512;
const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--disable-background-networking",
    `--window-size=${size},${size}`,
    "--use-fake-device-for-media-stream",
    "--use-fake-ui-for-media-stream",
    `--use-file-for-fake-audio-capture=${path.resolve(wav)}`,
    "--autoplay-policy=no-user-gesture-required",
  ],
});
let code = 0;
const logs = [];
try {
  const page = await browser.newPage();
  page.on("console", (m) => logs.push(m.text()));
  page.on("pageerror", (e) => logs.push(String(e)));
  await page.setViewport({ width: size, height: size });
  await page.goto(url, { waitUntil: "load" });
  const wait = async (what, fn, ms) => {
    const until = Date.now() + ms;
    for (;;) {
      const s = await page.evaluate(() => window.adamesh && { ...window.adamesh, header: undefined });
      if (s && s.error) throw new Error(`page error: ${s.error}`);
      if (s && fn(s)) return s;
      if (Date.now() > until) throw new Error(`timed out waiting for ${what}: ${JSON.stringify(s)}`);
      await new Promise((r) => setTimeout(r, 10));
    }
  };
  await wait("the head", (s) => s.status === "ready", 60000);
  await new Promise((r) => setTimeout(r, 300));
  const closedBox = await page.evaluate(() => window.adameshMouthBox());
  await page.screenshot({ path: path.join(outDir, "closed.png"), clip: { x: 0, y: 0, width: size, height: size } });
  await page.evaluate(() => window.adameshStart());
  const streaming = await wait("frames", (s) => s.frames >= 25, 60000);
  // Parted lips, not only a lowered jaw: a frame with jawOpen high but mouthClose too shows little of the inside.
  const open = await wait("an open mouth", (s) => s.jawOpen >= 0.3 && s.lipGap >= 0.3, 60000);
  await page.evaluate(() => { window.adamesh.freeze = true; });
  const held = await page.evaluate(() => window.adamesh.jawOpen);
  // Two animation frames: the held face is drawn.
  await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
  const openBox = await page.evaluate(() => window.adameshMouthBox());
  await page.screenshot({ path: path.join(outDir, "open.png"), clip: { x: 0, y: 0, width: size, height: size } });
  const header = await page.evaluate(() => window.adamesh.header);
  await page.evaluate(() => window.adameshStop());
  console.log(JSON.stringify({ size, closedBox, openBox, jawOpen: held, frames: open.frames,
    framesAt25: streaming.frames, lastLatencyMs: open.lastLatencyMs, sampleRate: header.sample_rate,
    blendshapes: header.blendshape_names.length, status: open.status, logs }));
} catch (e) {
  console.error(String((e && e.stack) || e), logs.join("\n"));
  code = 1;
} finally {
  await browser.close();
}
process.exit(code);
