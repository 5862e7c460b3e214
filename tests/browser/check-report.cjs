// Loads a report page in headless Chromium and says what a reader would see: errors, failed or
// external requests, every image's decoded size, the section ids, and a screenshot of each image
// (tests/demo.rs checks the screenshots are not blank).
//
//   node check-report.cjs PLAYWRIGHT_CORE_DIR CHROMIUM REPORT.html OUT_DIR
// Prints one JSON object on stdout.
const [playwrightDir, chromiumPath, report, outDir] = process.argv.slice(2);
const { chromium } = require(playwrightDir);
const path = require('path');

(async () => {
  const browser = await chromium.launch({
    executablePath: chromiumPath,
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
           '--disable-background-networking', '--disable-component-update', '--disable-sync'],
  });
  const errors = [];
  const page = await browser.newPage({ viewport: { width: 1200, height: 900 } });
  page.on('console', (m) => { if (m.type() === 'error') errors.push('console: ' + m.text()); });
  page.on('pageerror', (e) => errors.push('page error: ' + e.message));
  page.on('requestfailed', (r) => errors.push('request failed: ' + r.url().slice(0, 80)));
  page.on('request', (r) => {
    const u = r.url();
    if (!u.startsWith('data:') && !u.startsWith('file:')) errors.push('external request: ' + u);
  });
  await page.goto('file://' + path.resolve(report), { waitUntil: 'load' });
  const images = await page.evaluate(() => Array.from(document.images).map((img) => ({
    alt: img.alt, complete: img.complete, width: img.naturalWidth, height: img.naturalHeight,
  })));
  const sections = await page.evaluate(() =>
    Array.from(document.querySelectorAll('section')).map((s) => s.id));
  const text = await page.evaluate(() => document.body.innerText);
  const handles = await page.$$('img');
  const shots = [];
  for (let i = 0; i < handles.length; i++) {
    const file = path.join(outDir, `image-${i}.png`);
    await handles[i].screenshot({ path: file });
    shots.push(file);
  }
  const pageShot = path.join(outDir, 'page.png');
  await page.screenshot({ path: pageShot, fullPage: true });
  await browser.close();
  console.log(JSON.stringify({ errors, images, sections, shots, page: pageShot, text }));
})().catch((e) => { console.error('browser check failed: ' + e); process.exit(2); });
