// npm run build: bundles src/main.js into ../server/static/app.js (minified, no source map)
// and copies src/index.html and src/style.css next to it.
import { copyFileSync, mkdirSync } from "node:fs";
import { fileURLToPath } from "node:url";
import { build } from "esbuild";

const here = (/** @type {string} */ p) => fileURLToPath(new URL(p, import.meta.url));
const out = here("../server/static/");

mkdirSync(out, { recursive: true });
await build({
  entryPoints: [here("src/main.js")],
  outfile: `${out}app.js`,
  bundle: true,
  minify: true,
  sourcemap: false,
  format: "iife",
  target: ["es2022"],
  logLevel: "warning",
});
for (const name of ["index.html", "style.css"]) copyFileSync(here(`src/${name}`), `${out}${name}`);
