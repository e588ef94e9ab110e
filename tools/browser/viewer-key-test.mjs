// The viewer against a server that requires an API key: the page itself
// loads without one, asks for the key on the first refused call (again
// after a wrong one), keeps it for the tab and filters with it.
//
//   node viewer-key-test.mjs BASE_URL KEY NOISY.ply
import { launch } from './chromium.mjs';

const [base, key, noisyPly] = process.argv.slice(2);
if (!noisyPly) {
  console.error('usage: node viewer-key-test.mjs BASE_URL KEY NOISY.ply');
  process.exit(2);
}

let failures = 0;
function check(ok, what) {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
  if (!ok) failures++;
}

const browser = await launch();
try {
  const page = await (await browser.newContext({ viewport: { width: 1280, height: 720 } })).newPage();
  const asked = [];
  // First a wrong key, then the right one.
  page.on('dialog', (d) => {
    asked.push(d.message());
    d.accept(asked.length === 1 ? 'not-the-key-0123456789' : key);
  });
  const sent = [];
  page.on('request', (r) => r.url().startsWith(base) && sent.push([new URL(r.url()).pathname, r.headers().authorization || '']));
  await page.goto(`${base}/`);
  await page.waitForSelector('body[data-ready=true]', { timeout: 30_000 });
  await page.waitForFunction(() => document.querySelector('#stat-server').textContent.includes('on '), null, { timeout: 30_000 });
  check(asked.length === 2, `the page asked for the key, and again after a wrong one (${asked.join(' / ')})`);
  check(await page.evaluate(() => sessionStorage.getItem('hybridpf-api-key')) === key, 'the key is kept for the tab');
  await page.setInputFiles('#file', noisyPly);
  await page.waitForSelector('body[data-state=done], body[data-state=error]', { timeout: 300_000 });
  check(await page.locator('#error').isHidden(), `filtered with the key: ${await page.textContent('#error')}`);
  check(asked.length === 2, 'not asked again');
  const filters = sent.filter(([p]) => p === '/filter');
  check(filters.length > 0 && filters.every(([, a]) => a === `Bearer ${key}`), `every /filter call carried the key (${filters.length})`);
  check(sent.filter(([p]) => p === '/' || p.startsWith('/viewer.')).every(([, a]) => a === ''), 'the page and its files loaded without it');
} finally {
  await browser.close();
}
if (failures) {
  console.error(`${failures} browser check(s) failed`);
  process.exit(1);
}
console.log('browser key test passed');
