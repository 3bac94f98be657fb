/**
 * Column ring buffer for telemetry samples: fixed memory, zero-copy windows.
 *
 * Each column is a Float64Array of twice the capacity; sample i is written at
 * `i % cap` and at `i % cap + cap`, so the newest `n <= cap` samples are always one
 * contiguous `subarray` — uPlot draws it without a copy, and memory never grows
 * however long the console stays open. Old samples are overwritten (counted).
 */
export class ColumnRing {
  /**
   * @param {string[]} columns names, e.g. ["t_s", "T_display_c", ...]
   * @param {number} capacity samples kept (e.g. 120 s x 1000 Hz)
   */
  constructor(columns, capacity) {
    this.columns = columns.slice();
    this.capacity = Math.max(1, Math.floor(capacity));
    /** @type {Record<string, Float64Array>} */
    this.data = {};
    for (const c of this.columns) this.data[c] = new Float64Array(2 * this.capacity).fill(NaN);
    this.head = 0; // index where the next sample goes, in [0, cap)
    this.length = 0; // valid samples, <= cap
    this.total = 0; // samples ever pushed
    /** columns that have arrived in at least one batch (others hold only NaN) */
    this.seen = new Set();
  }

  clear() {
    for (const c of this.columns) this.data[c].fill(NaN);
    this.head = 0;
    this.length = 0;
    this.seen.clear();
  }

  /**
   * Append a batch given as columns of equal length (missing columns become NaN).
   * @param {Record<string, ArrayLike<number|boolean|null>>} batch
   * @returns {number} samples appended
   */
  push(batch) {
    const first = batch[this.columns[0]];
    if (!first) return 0;
    const n = first.length;
    const cap = this.capacity;
    // A batch longer than the buffer: only its newest `cap` samples can be kept.
    const skip = Math.max(0, n - cap);
    for (const c of this.columns) {
      const src = batch[c];
      if (src) this.seen.add(c);
      const dst = this.data[c];
      let h = this.head;
      for (let k = skip; k < n; k++) {
        let v = src ? src[k] : NaN;
        if (v === true) v = 1;
        else if (v === false) v = 0;
        else if (v === null || v === undefined) v = NaN;
        dst[h] = v;
        dst[h + cap] = v;
        h = h + 1 === cap ? 0 : h + 1;
      }
    }
    const kept = n - skip;
    this.head = (this.head + kept) % cap;
    this.length = Math.min(cap, this.length + kept);
    this.total += n;
    return n;
  }

  /**
   * The newest `count` samples ending `back` samples before the newest, as views.
   * @param {number} count
   * @param {number} [back=0]
   * @returns {Record<string, Float64Array>}
   */
  window(count, back = 0) {
    const cap = this.capacity;
    back = Math.max(0, Math.min(back, this.length));
    count = Math.max(0, Math.min(count, this.length - back));
    // The newest sample sits at head-1; the copy at +cap makes [end-count, end) contiguous.
    const end = this.head + cap - back;
    const start = end - count;
    /** @type {Record<string, Float64Array>} */
    const out = {};
    for (const c of this.columns) out[c] = this.data[c].subarray(start, end);
    return out;
  }

  /** The newest value of a column, or NaN. */
  last(column) {
    if (this.length === 0) return NaN;
    const i = (this.head + this.capacity - 1) % this.capacity;
    return this.data[column][i];
  }

  /** Index of the first sample (within the last `count`) whose column value >= x. */
  static lowerBound(arr, x) {
    let lo = 0;
    let hi = arr.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (arr[mid] < x) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }
}
