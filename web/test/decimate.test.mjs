// The plot decimator keeps every peak (min/max per bucket) in fixed output buffers.
import assert from "node:assert/strict";
import test from "node:test";
import { Decimator } from "../src/lib/decimate.js";

test("short input is passed through untouched", () => {
  const d = new Decimator(["t", "y"], 10);
  const cols = { t: Float64Array.from([0, 1, 2]), y: Float64Array.from([5, 6, 7]) };
  assert.equal(d.run(cols), cols);
});

test("a one-sample spike survives decimation 1000:1", () => {
  const n = 100_000;
  const t = new Float64Array(n).map((_, i) => i / 1000);
  const y = new Float64Array(n).fill(32);
  y[54_321] = 45; // a spike above the 43 C limit
  y[77_777] = 10; // and a dip
  const d = new Decimator(["t", "y"], 200);
  const out = d.run({ t, y });
  assert.equal(out.t.length, 200);
  assert.equal(Math.max(...out.y), 45);
  assert.equal(Math.min(...out.y), 10);
  // times stay monotonic and span the input
  assert.equal(out.t[0], 0);
  assert.equal(out.t[199], t[n - 1]);
  for (let i = 1; i < 200; i++) assert.ok(out.t[i] >= out.t[i - 1]);
});

test("min and max keep the order they happened in", () => {
  const t = Float64Array.from({ length: 8 }, (_, i) => i);
  const y = Float64Array.from([0, 9, 1, 1, 5, 5, -3, 5]); // bucket 1 [0,9,1,1]: up; bucket 2: max first
  const out = new Decimator(["t", "y"], 4).run({ t, y });
  assert.deepEqual([...out.y], [0, 9, 5, -3]);
});

test("output buffers are reused across calls (no growth)", () => {
  const d = new Decimator(["t", "y"], 100);
  const t = new Float64Array(5000).map((_, i) => i);
  const a = d.run({ t, y: t });
  const b = d.run({ t, y: t });
  assert.equal(a.t.buffer, b.t.buffer);
});
