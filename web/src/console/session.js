/** Sessions panel (filled in once the experiments API lands). */
export function initSession() {}
