/**
 * Every server path the pages use, in one place (the server's contract is docs/api.md).
 * If the API moves, this file and nothing else changes.
 */
export const EP = {
  health: "/api/health",
  control: "/api/control",
  coupling: "/api/control/coupling",
  neutral: "/api/control/neutral",
  limits: "/api/control/limits",
  estop: "/api/control/estop",
  reset: "/api/control/reset",
  touch: "/api/sim/touch",
  release: "/api/sim/release",
  materials: "/api/sim/materials",
  // material identification (issue 9): the declared object temperature, the lab's library
  objectTemp: "/api/identification/object-temperature",
  library: "/api/identification/library",
  libraryObject: (name) => `/api/identification/library/${encodeURIComponent(name)}`,
  telemetry: "/ws/telemetry",
  // experiments (issue 6)
  subjects: "/api/subjects",
  protocols: "/api/protocols",
  sessions: "/api/sessions",
  session: (id) => `/api/sessions/${id}`,
  sessionTrials: (id) => `/api/sessions/${id}/trials`,
  sessionLive: (id) => `/api/sessions/${id}/live`,
  sessionReport: (id) => `/api/sessions/${id}/report`,
  sessionEvents: (id, kind) => `/api/sessions/${id}/events${kind ? `?kind=${kind}` : ""}`,
  sessionExport: (id, fmt) => `/api/sessions/${id}/export?format=${fmt}`,
  sessionAction: (id, action) => `/api/sessions/${id}/${action}`,
  trialSamples: (id) => `/api/trials/${id}/samples?format=csv`,
};
