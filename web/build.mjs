// Build the two pages (and the login page) into web/dist with esbuild.
//   dist/console.html  dist/subject.html  dist/login.html  dist/station.html  (src/*/index.html)
//   dist/assets/{console,subject,login,station}.{js,css}             (bundled, minified, with sourcemaps)
// Each page's main.js imports its CSS; esbuild writes it beside the script.
// `node build.mjs --watch` rebuilds on change. The server (server/api/pages.py) serves dist/.
import { build, context } from "esbuild";
import { copyFileSync, mkdirSync, rmSync, writeFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const src = join(here, "src");
const dist = join(here, "dist");
const pages = ["console", "subject", "login", "station"];

rmSync(dist, { recursive: true, force: true });
mkdirSync(join(dist, "assets"), { recursive: true });
for (const p of pages) copyFileSync(join(src, p, "index.html"), join(dist, `${p}.html`));

const options = {
  // Each main.js imports its own CSS, which esbuild writes beside it as assets/<page>.css.
  entryPoints: Object.fromEntries(pages.map((p) => [p, join(src, p, "main.js")])),
  outdir: join(dist, "assets"),
  entryNames: "[name]",
  bundle: true,
  format: "esm",
  target: ["es2022", "chrome110", "firefox110", "safari16"],
  minify: true,
  sourcemap: true,
  legalComments: "linked",
  logLevel: "info",
};

if (process.argv.includes("--watch")) {
  const ctx = await context(options);
  await ctx.watch();
  console.log("watching web/src for changes");
} else {
  await build(options);
  writeFileSync(join(dist, ".stamp"), new Date().toISOString() + "\n");
}
