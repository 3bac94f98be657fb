/**
 * A QR code for the subject's join URL, drawn as SVG rects through the DOM (no innerHTML),
 * so a tablet's camera opens /s/<code> directly. Error correction M (15 %).
 */
import qrcode from "qrcode-generator";

const SVG = "http://www.w3.org/2000/svg";

/** Replace the children of `container` with a QR code of `text`. */
export function renderQr(container, text) {
  const qr = qrcode(0, "M");
  qr.addData(text);
  qr.make();
  const n = qr.getModuleCount();
  const margin = 2;
  const size = n + 2 * margin;
  const svg = document.createElementNS(SVG, "svg");
  svg.setAttribute("viewBox", `0 0 ${size} ${size}`);
  svg.setAttribute("shape-rendering", "crispEdges");
  svg.setAttribute("role", "img");
  svg.setAttribute("aria-label", `QR code: ${text}`);
  const bg = document.createElementNS(SVG, "rect");
  bg.setAttribute("width", String(size));
  bg.setAttribute("height", String(size));
  bg.setAttribute("fill", "#fff");
  svg.append(bg);
  // One path for all dark modules keeps the DOM small.
  let d = "";
  for (let r = 0; r < n; r++) for (let c = 0; c < n; c++) if (qr.isDark(r, c)) d += `M${c + margin},${r + margin}h1v1h-1z`;
  const path = document.createElementNS(SVG, "path");
  path.setAttribute("d", d);
  path.setAttribute("fill", "#000");
  svg.append(path);
  container.replaceChildren(svg);
  container.dataset.text = text;
}
