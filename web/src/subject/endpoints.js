/**
 * The subject page's only server paths (docs/api.md, "Subject"). Kept apart from the
 * console's endpoint list so that nothing of the console is bundled into this page.
 */
export const SUBJECT = {
  /** the current message; 404 for an unknown, expired or ended code (joining = this GET) */
  current: (code) => `/api/subject/${encodeURIComponent(code)}`,
  /** long poll: answers when the message's version exceeds `after` (or after ~25 s) */
  next: (code, after) => `/api/subject/${encodeURIComponent(code)}/next?after=${after}`,
  /** {prompt_id, answer, reaction_time_s?, confidence?} */
  answer: (code) => `/api/subject/${encodeURIComponent(code)}/answer`,
};
