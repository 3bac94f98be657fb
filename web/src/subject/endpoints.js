/**
 * The subject page's only server paths (docs/api.md, "Subject"). Kept apart from the
 * console's endpoint list so that nothing of the console is bundled into this page.
 */
export const SUBJECT = {
  join: "/api/subject/join",
  prompt: (code, after) => `/api/subject/${encodeURIComponent(code)}/prompt?after=${after}`,
  answer: (code) => `/api/subject/${encodeURIComponent(code)}/answer`,
};
