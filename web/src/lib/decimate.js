/**
 * Min/max decimation for drawing: at most two points per bucket, so a 60 s window at 1 kHz
 * (60,000 samples) is drawn as ~2 points per screen pixel while every peak stays visible —
 * what matters on a safety display is that a spike is never hidden between two drawn points.
 *
 * Output goes into caller-owned, preallocated buffers (no allocation per frame). For each
 * bucket the x column gets the bucket's first and last time; every other column gets its min
 * and max, in the order they occurred, so the drawn envelope is exact.
 */
export class Decimator {
  /** @param {string[]} columns first one is x (time); @param {number} maxPoints even */
  constructor(columns, maxPoints) {
    this.columns = columns.slice();
    this.resize(maxPoints);
  }

  resize(maxPoints) {
    this.maxPoints = Math.max(4, 2 * Math.ceil(maxPoints / 2));
    this.out = {};
    for (const c of this.columns) this.out[c] = new Float64Array(this.maxPoints);
  }

  /**
   * @param {Record<string, ArrayLike<number>>} cols views of equal length
   * @returns {Record<string, Float64Array>} views into the output buffers (or `cols` itself
   *          when it is short enough to draw as is)
   */
  run(cols) {
    const [xName, ...yNames] = this.columns;
    const x = cols[xName];
    const n = x.length;
    if (n <= this.maxPoints) return cols;
    const buckets = this.maxPoints / 2;
    const size = n / buckets;
    const ox = this.out[xName];
    for (let b = 0; b < buckets; b++) {
      const i0 = Math.floor(b * size);
      const i1 = Math.min(n, Math.floor((b + 1) * size)); // exclusive
      ox[2 * b] = x[i0];
      ox[2 * b + 1] = x[i1 - 1];
    }
    for (const name of yNames) {
      const y = cols[name];
      const oy = this.out[name];
      if (!y) {
        oy.fill(NaN);
        continue;
      }
      for (let b = 0; b < buckets; b++) {
        const i0 = Math.floor(b * size);
        const i1 = Math.min(n, Math.floor((b + 1) * size));
        let lo = y[i0];
        let hi = y[i0];
        let ilo = i0;
        let ihi = i0;
        for (let i = i0 + 1; i < i1; i++) {
          const v = y[i];
          if (v < lo) {
            lo = v;
            ilo = i;
          } else if (v > hi) {
            hi = v;
            ihi = i;
          }
        }
        if (ilo <= ihi) {
          oy[2 * b] = lo;
          oy[2 * b + 1] = hi;
        } else {
          oy[2 * b] = hi;
          oy[2 * b + 1] = lo;
        }
      }
    }
    const views = {};
    for (const c of this.columns) views[c] = this.out[c].subarray(0, this.maxPoints);
    return views;
  }
}
