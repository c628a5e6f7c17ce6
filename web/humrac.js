// What HuMRAC is doing, from the telemetry stream: per sample off, active (the reference is valid
// and the adaptive moment acts), fading (the reference went invalid or the switch went off and the
// last moment is being faded out) or faded (switched on, but the reference is invalid and the
// adaptive moment is zero), and the share of each over the last strides (heel strike to heel
// strike of the prosthetic side). HuMRAC fades out wherever the reference is invalid (e.g. the CLME
// reference outside its trained range), so within one stride it can be active in swing and faded
// in stance: the shares say for how much of the stride it works.
import { FLAG, T, num } from "./messages.js";

export const HUMRAC_STRIDES = 10;   // strides the shares are taken over
const KINDS = ["off", "active", "fading", "faded"];
const TAU_ZERO_NM = 1e-3;           // |tau_a| below this is no adaptive moment

function zero() { return { off: 0, active: 0, fading: 0, faded: 0 }; }

export class HumracMonitor {
  constructor() {
    this.strides = [];       // counts per kind of the last complete strides, oldest first
    this.current = zero();   // counts of the stride in progress
    this.now = null;         // kind of the newest sample
  }

  /** One telemetry batch (`TelemetryBatch`): classify its samples, close strides at heel strikes. */
  ingest(m) {
    const on = !!(m.flags & FLAG.HUMRAC);
    const hs = m.heel_strike_t_s;
    let h = 0;
    for (let i = 0; i < m.t_s.length; i++) {
      while (h < hs.length && hs[h] <= m.t_s[i]) { this.closeStride(); h++; }
      const tau = m.tau_adaptive_nm[i];
      const acting = tau !== null && Math.abs(tau) > TAU_ZERO_NM;
      let kind;
      if (!on) kind = acting ? "fading" : "off";
      else if (m.reference_deg[i] === null) kind = acting ? "fading" : "faded";
      else kind = "active";
      this.current[kind] += 1;
      this.now = kind;
    }
    for (; h < hs.length; h++) this.closeStride();
  }

  closeStride() {
    const n = KINDS.reduce((acc, k) => acc + this.current[k], 0);
    if (n) this.strides.push(this.current);
    if (this.strides.length > HUMRAC_STRIDES) this.strides.shift();
    this.current = zero();
  }

  /**
   * The status to show: null before any sample; else {now, strides, share: {kind: 0..1}}, the
   * shares over the last complete strides (over the samples so far while there is none).
   */
  status() {
    if (this.now === null) return null;
    const sum = zero();
    const parts = this.strides.length ? this.strides : [this.current];
    for (const c of parts) for (const k of KINDS) sum[k] += c[k];
    const n = KINDS.reduce((acc, k) => acc + sum[k], 0) || 1;
    return { now: this.now, strides: this.strides.length,
             share: Object.fromEntries(KINDS.map((k) => [k, sum[k] / n])) };
  }
}

const SHOWN = ["active", "fading", "faded", "off"];   // the order the shares are listed in
const STEADY = 0.9;                                    // active this share of the strides: no warning

/** Words for a `HumracMonitor.status()`: {strip, now, cls} (strip text, the newest sample's kind, chip class). */
export function humracWords(st) {
  if (st.share.off === 1) return { strip: T.humracShares(T.humracKinds.off, 0), now: T.humracKinds.off, cls: "muted" };
  const parts = SHOWN.filter((k) => st.share[k] >= 0.005)
    .map((k) => (st.share[k] > 0.995 ? T.humracKinds[k] : `${T.humracKinds[k]} ${num(100 * st.share[k], 0)} %`));
  const cls = st.share.active >= STEADY ? "ok" : "warn";
  return { strip: T.humracShares(parts.join(" · "), st.strides), now: T.humracNow(T.humracKinds[st.now]), cls };
}
