/**
 * When and how an identification answer was decided, in the panel's words (pure: node-tested).
 *
 * `after_s` is the seconds of contact the answer rests on; `decided_at_deadline` says the
 * server's 1.2 s wall-clock deadline made it (a check cut short on a loaded machine, or the
 * previous check's estimate: docs/identification.md "Under load"), so the experimenter knows
 * an answer on 0.4 s of contact is looser than one on 0.95 s.
 */
import { fmt } from "../lib/dom.js";

export function decidedText(ev) {
  const when = ev.after_s != null ? `decided ${fmt(ev.after_s, 2)} s after contact` : "decided at contact end";
  return ev.decided_at_deadline ? `${when}, at the deadline` : when;
}
