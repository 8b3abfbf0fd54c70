// Plays a glTF take with three.js in headless Chromium and takes two screenshots: at the frame with the
// largest jawOpen (open.png) and at the one with the smallest (closed.png). Prints the page's facts as JSON.
// Usage: node screenshot.mjs TAKE.glb OUT_DIR    (Chromium: $CHROMIUM, default /usr/bin/chromium)
import http from "node:http";
import { readFile, mkdir } from "node:fs/promises";
import path from "node:path";
import { fileURLToPath } from "node:url";
import puppeteer from "puppeteer-core";

const here = path.dirname(fileURLToPath(import.meta.url));
const [glb, outDir] = process.argv.slice(2);
if (!glb || !outDir) {
  console.error("usage: node screenshot.mjs TAKE.glb OUT_DIR");
  process.exit(2);
}
await mkdir(outDir, { recursive: true });

const types = { ".html": "text/html", ".js": "text/javascript", ".glb": "model/gltf-binary" };
const threeRoot = path.join(here, "node_modules", "three");
// Serves only the page, the take and files under node_modules/three.
const server = http.createServer(async (req, res) => {
  const url = decodeURIComponent(new URL(req.url, "http://x").pathname);
  let file = null;
  if (url === "/favicon.ico") return res.writeHead(204).end();
  if (url === "/") file = path.join(here, "page.html");
  else if (url === "/take.glb") file = glb;
  else if (url.startsWith("/three/")) {
    const f = path.normalize(path.join(threeRoot, url.slice("/three/".length)));
    if (f.startsWith(threeRoot + path.sep)) file = f;
  }
  try {
    if (!file) throw new Error("not served");
    const body = await readFile(file);
    res.writeHead(200, { "content-type": types[path.extname(file)] || "application/octet-stream" });
    res.end(body);
  } catch {
    res.writeHead(404);
    res.end();
  }
});
await new Promise((ok) => server.listen(0, "127.0.0.1", ok));
const port = server.address().port;

const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [
    "--no-sandbox", // as root in CI containers
    "--use-angle=swiftshader", // software WebGL: no GPU needed
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--window-size=512,512",
  ],
});
let code = 0;
try {
  const page = await browser.newPage();
  const logs = [];
  page.on("console", (m) => logs.push(m.text()));
  page.on("pageerror", (e) => logs.push(String(e)));
  await page.setViewport({ width: 512, height: 512 });
  await page.goto(`http://127.0.0.1:${port}/`, { waitUntil: "load" });
  const take = await page.evaluate(() => window.take);
  if (take.error) throw new Error(`${take.error}\n${logs.join("\n")}`);
  const shot = async (t, name) => {
    const r = await page.evaluate((t) => window.renderAt(t), t);
    await page.screenshot({ path: path.join(outDir, name), clip: { x: 0, y: 0, width: 512, height: 512 } });
    return { time: t, ...r };
  };
  const open = await shot(take.openTime, "open.png");
  const closed = await shot(take.closedTime, "closed.png");
  console.log(JSON.stringify({ ...take, open, closed, logs }));
} catch (e) {
  console.error(String(e && e.stack || e));
  code = 1;
} finally {
  await browser.close();
  server.close();
}
process.exit(code);
