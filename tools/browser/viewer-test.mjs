// The viewer in a real browser (Debian's chromium through playwright-core):
// loads GET /, uploads clouds through the page's file input, waits for the
// filtered view, and checks what a user would see. Exits non-zero on any
// failed check; saves screenshots to OUT_DIR.
//
//   node viewer-test.mjs BASE_URL OUT_DIR NOISY.ply LAZ_FIXTURE
import { launch } from './chromium.mjs';
import fs from 'node:fs';
import path from 'node:path';

const [base, outDir, noisyPly, lazFixture] = process.argv.slice(2);
if (!lazFixture) {
  console.error('usage: node viewer-test.mjs BASE_URL OUT_DIR NOISY.ply LAZ_FIXTURE');
  process.exit(2);
}
fs.mkdirSync(outDir, { recursive: true });

let failures = 0;
function check(ok, what) {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
  if (!ok) failures++;
}

/** The point count a PLY header or the server declares. */
function plyVertexCount(file) {
  const head = fs.readFileSync(file).subarray(0, 4096).toString('latin1');
  return Number(/element vertex (\d+)/.exec(head)[1]);
}

async function pointCount(file) {
  const res = await fetch(`${base}/v1/points`, { method: 'POST', body: fs.readFileSync(file) });
  return Number(res.headers.get('x-point-count'));
}

const browser = await launch();
try {
  const context = await browser.newContext({ viewport: { width: 1280, height: 720 } });
  const page = await context.newPage();
  const consoleErrors = [];
  page.on('console', (m) => m.type() === 'error' && consoleErrors.push(m.text()));
  page.on('pageerror', (e) => consoleErrors.push(String(e)));
  const external = [];
  page.on('request', (r) => !r.url().startsWith(base) && !r.url().startsWith('blob:') && !r.url().startsWith('data:') && external.push(r.url()));

  await page.goto(`${base}/`);
  await page.waitForSelector('body[data-ready=true]', { timeout: 30_000 });
  check((await page.locator('#error').isHidden()), 'the page starts without an error (WebGL2 available)');
  check((await page.textContent('#stat-server')).includes('on '), `the server is described: ${await page.textContent('#stat-server')}`);

  // 1. A noisy sample shape: uploaded, filtered, drawn.
  const expected = plyVertexCount(noisyPly);
  const t0 = Date.now();
  await page.setInputFiles('#file', noisyPly);
  await page.waitForSelector('body[data-state=done], body[data-state=error]', { timeout: 300_000 });
  const seconds = (Date.now() - t0) / 1000;
  check(await page.locator('#error').isHidden(), `no error after the upload: ${await page.textContent('#error')}`);
  const shownPoints = (await page.textContent('#stat-points')).replace(/,/g, '');
  check(Number(shownPoints) === expected, `the page shows the server's point count (${shownPoints}, file has ${expected})`);
  const noise = await page.textContent('#stat-noise');
  check(/% of the radius/.test(noise), `the estimated noise level is shown: ${noise}`);
  const total = await page.textContent('#stat-total');
  check(/\d/.test(total), `the server's total time is shown: ${total}`);
  const legendMax = await page.textContent('#legend-max');
  check(Number(legendMax) > 0, `the legend's top is a displacement in cloud units: ${legendMax}`);
  const pixels = await page.evaluate(() => window.hybridpfViewer.drawnPixels());
  check(pixels.drawn > 0.01 * pixels.total, `the canvas is not blank: ${pixels.drawn} of ${pixels.total} pixels drawn`);
  check(await page.locator('#download').isVisible(), 'the filtered file is offered for download');
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('#download')]);
  const saved = path.join(outDir, download.suggestedFilename());
  await download.saveAs(saved);
  check(plyVertexCount(saved) === expected, `the download is the filtered cloud (${download.suggestedFilename()}, ${plyVertexCount(saved)} points)`);
  // The mesh is y up: turning the up axis turns the view.
  const zUp = await page.screenshot();
  await page.selectOption('#up', 'y');
  await page.waitForTimeout(100);
  check(!zUp.equals(await page.screenshot()), 'choosing the up axis turns the view');
  await page.screenshot({ path: path.join(outDir, 'viewer-split.png') });

  // The other layouts draw too.
  await page.selectOption('#mode', 'side');
  const side = await page.evaluate(() => window.hybridpfViewer.drawnPixels());
  check(side.drawn > 0.01 * side.total, `side by side draws: ${side.drawn} pixels`);
  await page.screenshot({ path: path.join(outDir, 'viewer-side-by-side.png') });
  // Orbit and zoom with the mouse: the picture changes.
  const before = await page.screenshot();
  await page.mouse.move(400, 400);
  await page.mouse.down();
  await page.mouse.move(520, 360, { steps: 5 });
  await page.mouse.up();
  await page.mouse.wheel(0, -300);
  await page.waitForTimeout(200);
  const after = await page.screenshot();
  check(!before.equals(after), 'orbiting and zooming change the view');
  await page.selectOption('#mode', 'split');

  // 2. A LAZ file, as a job: decoded by the server for the page, filtered
  // as LAZ through /v1/jobs (the path clouds over 1M points take).
  const lazPoints = await pointCount(lazFixture);
  await page.check('#as-job');
  await page.setInputFiles('#file', lazFixture);
  await page.waitForSelector('body[data-state=done], body[data-state=error]', { timeout: 300_000 });
  check(await page.locator('#error').isHidden(), `LAZ: no error: ${await page.textContent('#error')}`);
  const lazShown = Number((await page.textContent('#stat-points')).replace(/,/g, ''));
  check(lazShown === lazPoints, `LAZ: the page shows ${lazShown} points, the server read ${lazPoints}`);
  const lazTotal = await page.textContent('#stat-total');
  check(/\(job\)/.test(lazTotal), `LAZ: filtered as a job (${lazTotal})`);
  const lazPixels = await page.evaluate(() => window.hybridpfViewer.drawnPixels());
  check(lazPixels.drawn > 0, `LAZ: drawn (${lazPixels.drawn} pixels)`);
  await page.screenshot({ path: path.join(outDir, 'viewer-laz.png') });

  await page.uncheck('#as-job');

  // 3. Not a cloud: the server's refusal, in its own words.
  const junk = path.join(outDir, 'not-a-cloud.ply');
  fs.writeFileSync(junk, 'ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n');
  const words = await (await fetch(`${base}/v1/points`, { method: 'POST', body: fs.readFileSync(junk) })).json();
  await page.setInputFiles('#file', junk);
  await page.waitForSelector('body[data-state=error]', { timeout: 60_000 });
  const shown = await page.textContent('#error');
  check(shown === words.error, `a refusal is shown as the server words it: "${shown}"`);
  await page.screenshot({ path: path.join(outDir, 'viewer-error.png') });

  check(external.length === 0, `nothing loaded from outside the server (${external.join(', ') || 'none'})`);
  // The one refusal above is logged by the browser as a failed load; nothing else may be.
  const unexpected = consoleErrors.filter((e) => !/Failed to load resource: .* 400 \(Bad Request\)/.test(e));
  check(unexpected.length === 0, `no other console errors (${unexpected.join(' | ') || 'none'})`);
  console.log(`filtered view after ${seconds.toFixed(1)} s (${expected} points)`);
} finally {
  await browser.close();
}
if (failures) {
  console.error(`${failures} browser check(s) failed`);
  process.exit(1);
}
console.log('browser test passed');
