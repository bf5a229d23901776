// npm run build: bundles src/main.js (the spectator page) into ../server/static/app.js and
// src/perform.js (the performer page) into ../server/static/perform.js (its Web Worker,
// src/performer_worker.js, into performer_worker.js; the spectator's, src/spectator_worker.js,
// into spectator_worker.js), src/bench.js (the
// browser benchmark's page) into bench.js (minified, no source maps), and copies the pages,
// their styles and MuJoCo's WebAssembly next to them.
import { copyFileSync, mkdirSync } from "node:fs";
import { createRequire } from "node:module";
import { fileURLToPath } from "node:url";
import { build } from "esbuild";

const here = (/** @type {string} */ p) => fileURLToPath(new URL(p, import.meta.url));
const out = here("../server/static/");
const require = createRequire(import.meta.url);

mkdirSync(out, { recursive: true });
for (const [entry, bundle, format] of [
  ["src/main.js", "app.js", "iife"],
  ["src/perform.js", "perform.js", "esm"], // a module: MuJoCo's loader reads import.meta
  ["src/bench.js", "bench.js", "esm"], // `pliant bench browser`'s page
  ["src/performer_worker.js", "performer_worker.js", "esm"], // the performer's IK and tracker
  ["src/spectator_worker.js", "spectator_worker.js", "esm"], // the spectator page's socket
]) {
  await build({
    entryPoints: [here(entry)],
    outfile: `${out}${bundle}`,
    bundle: true,
    minify: true,
    sourcemap: false,
    format: /** @type {"iife" | "esm"} */ (format),
    target: ["es2022"],
    platform: "browser",
    external: ["module"], // the WebAssembly loader's Node branch, never taken in a page
    logLevel: "warning",
  });
}
for (const name of ["index.html", "style.css", "perform.html", "perform.css", "bench.html"]) {
  copyFileSync(here(`src/${name}`), `${out}${name}`);
}
copyFileSync(require.resolve("@mujoco/mujoco/mujoco.wasm"), `${out}mujoco.wasm`);
