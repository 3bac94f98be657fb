/** Report panel (filled in once the experiments API lands). */
export function initReport() {}
