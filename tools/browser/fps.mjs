// The viewer's frame rate in headless Chromium (software WebGL2 on
// SwiftShader: no GPU here), at 100K and 1M points per cloud, input and
// output both drawn (split view, 1280×720). The clouds are made in the page
// (a noisy torus and the same torus moved by a smooth field), so the
// figure is the renderer's, not the server's.
//
//   node fps.mjs BASE_URL [POINTS...]
import { chromium } from 'playwright-core';

const [base, ...sizes] = process.argv.slice(2);
const counts = sizes.length ? sizes.map(Number) : [100_000, 1_000_000];
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  headless: true,
  args: ['--no-sandbox', '--disable-background-networking', '--disable-component-update',
    '--disable-sync', '--no-first-run', '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
});
try {
  const page = await (await browser.newContext({ viewport: { width: 1280, height: 720 } })).newPage();
  await page.goto(`${base}/`);
  await page.waitForSelector('body[data-ready=true]');
  const renderer = await page.evaluate(() => {
    const gl = document.createElement('canvas').getContext('webgl2');
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    return ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
  });
  console.log(`renderer: ${renderer}`);
  console.log('| points per cloud | drawn per cloud | frames/s (requestAnimationFrame) | ms per frame, back to back |');
  console.log('|---|---|---|---|');
  for (const n of counts) {
    const r = await page.evaluate(async (n) => {
      const input = new Float32Array(3 * n);
      const output = new Float32Array(3 * n);
      let seed = 1;
      const rand = () => ((seed = (seed * 1103515245 + 12345) % 2147483648) / 2147483648);
      for (let i = 0; i < n; i++) {
        const u = 2 * Math.PI * rand();
        const v = 2 * Math.PI * rand();
        const x = (1 + 0.35 * Math.cos(v)) * Math.cos(u);
        const y = (1 + 0.35 * Math.cos(v)) * Math.sin(u);
        const z = 0.35 * Math.sin(v);
        output.set([x, y, z], 3 * i);
        input.set([x + 0.02 * (rand() - 0.5), y + 0.02 * (rand() - 0.5), z + 0.02 * (rand() - 0.5)], 3 * i);
      }
      window.hybridpfViewer.show(input, output);
      return [await window.hybridpfViewer.measureFps(4, false), await window.hybridpfViewer.measureFps(4, true)];
    }, n);
    const [rest, moving] = r;
    console.log(`| ${n.toLocaleString('en')} | all (at rest) | ${rest.rafFps.toFixed(1)} | ${rest.frameMs.toFixed(1)} |`);
    if (n > 250_000) console.log(`| ${n.toLocaleString('en')} | 250,000 (while moving) | ${moving.rafFps.toFixed(1)} | ${moving.frameMs.toFixed(1)} |`);
  }
} finally {
  await browser.close();
}
