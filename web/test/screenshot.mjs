// node test/screenshot.mjs URL OUT.png WIDTH HEIGHT: open the viewer page in headless Chromium (the system's
// /usr/bin/chromium, software WebGL), wait until it has rendered the scene and Spark's sort has settled, save a
// screenshot of the canvas and print one JSON line: the page's timings and counts.
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import puppeteer from 'puppeteer-core';

const [url, out, width, height] = process.argv.slice(2);
const profile = mkdtempSync(join(tmpdir(), 'splatpress-chromium-'));
const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  headless: true,
  userDataDir: profile,
  args: ['--no-sandbox', '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--disable-background-networking',
    '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-quic', '--ignore-gpu-blocklist',
    `--window-size=${width},${height}`],
});
try {
  const page = await browser.newPage();
  const messages = [];
  page.on('console', (m) => messages.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => messages.push(`pageerror: ${e.message}`));
  await page.setViewport({ width: Number(width), height: Number(height) });
  const start = Date.now();
  await page.goto(url, { waitUntil: 'load' });
  await page.waitForFunction(() => ['ready', 'error'].includes(document.body.dataset.state), { timeout: 120000 });
  const wallMs = Date.now() - start;
  const info = await page.evaluate(() => ({ state: document.body.dataset.state, ...window.splatpressViewer,
    navigationToReadyMs: window.splatpressViewer.sinceNavigationMs }));
  if (info.state !== 'ready') throw new Error(`the page failed: ${info.error}\n${messages.join('\n')}`);
  // Spark sorts in a worker: let a few sorts and frames pass before the screenshot
  await new Promise((r) => setTimeout(r, 3000));
  const canvas = await page.$('canvas');
  await canvas.screenshot({ path: out });
  delete info.useCamera;
  // step to the next carried camera with the keyboard, as a person would
  info.cameraName = await page.$eval('#camera-name', (e) => e.textContent);
  await page.keyboard.press(']');
  info.cameraNameAfterNext = await page.$eval('#camera-name', (e) => e.textContent);
  process.stdout.write(JSON.stringify({ ...info, wallMs, messages }) + '\n');
} finally {
  await browser.close();
  rmSync(profile, { recursive: true, force: true });
}
