/**
 * The subject page's only server paths (docs/api.md, "Subject"). Kept apart from the
 * console's endpoint list so that nothing of the console is bundled into this page.
 */
export const SUBJECT = {
  join: "/api/subject/join",
  prompt: (code) => `/api/subject/${encodeURIComponent(code)}/prompt`,
  answer: (code) => `/api/subject/${encodeURIComponent(code)}/answer`,
};
