// How often each kind of safety event starts per stride, against the baseline of the running
// schedule. Some events come with every stride of a given schedule (at Table I the virtual patient's
// knee touches a range wall and the torque meets its limit in most strides): the baseline is the
// rate over the first `BASELINE_STRIDES` strides after the schedule (version, model, HuMRAC) began,
// and an event is raised only while its rate over the last `RATE_STRIDES` strides departs from it.

export const RATE_STRIDES = 10;       // strides the current rate is taken over
export const BASELINE_STRIDES = 10;   // strides after a schedule change that make its baseline
const MARGIN = 1.5;                   // a rate above MARGIN x baseline + SLACK per stride departs from it
const SLACK = 0.2;

export class AlarmRates {
  constructor() {
    this.key = null;         // the running schedule ("version/model/humrac")
    this.strides = [];       // per complete stride: {kind: starts}, oldest first
    this.current = {};       // starts of the stride in progress
    this.baseline = null;    // {kind: starts per stride} once BASELINE_STRIDES strides ran under `key`
    this.sinceChange = [];   // the strides under `key` until the baseline is made
  }

  /** The schedule that runs now; a change starts a new baseline. */
  schedule(key) {
    if (key === this.key) return;
    Object.assign(this, { key, strides: [], current: {}, baseline: null, sinceChange: [] });
  }

  /** One start (rising edge) of an event kind. */
  start(kind) { this.current[kind] = (this.current[kind] || 0) + 1; }

  /** A heel strike of the prosthetic side: the stride in progress is complete. */
  stride() {
    this.strides.push(this.current);
    if (this.strides.length > RATE_STRIDES) this.strides.shift();
    if (this.baseline === null) {
      this.sinceChange.push(this.current);
      if (this.sinceChange.length >= BASELINE_STRIDES) this.baseline = perStride(this.sinceChange);
    }
    this.current = {};
  }

  /**
   * A kind's rate (starts per stride over the last strides), its baseline (null while it is being
   * made) and whether the rate departs from it; null before the first complete stride.
   */
  rate(kind) {
    if (!this.strides.length) return null;
    const now = perStride(this.strides)[kind] || 0;
    if (this.baseline === null) return { now, baseline: null, departs: false };
    const base = this.baseline[kind] || 0;
    return { now, baseline: base, departs: now > MARGIN * base + SLACK };
  }
}

function perStride(strides) {
  const out = {};
  for (const s of strides) for (const [k, n] of Object.entries(s)) out[k] = (out[k] || 0) + n;
  for (const k of Object.keys(out)) out[k] /= strides.length;
  return out;
}
