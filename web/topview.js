// Top view of the twin's layer: every cube a square of side d rotated by θ about the vertical,
// coloured by its state (solid / liquid / escaped), seen from above as the bench camera sees the dice.
// Frames come from GET /api/runs/{id}/frames/{k}; x, y in m with the walls at 0 and box.
"use strict";

const topview = (() => {
  const COLOURS = { solid: "#2563eb", liquid: "#f79009", escaped: "#d92d20" };

  /** Draw `frame` on `canvas` (CSS size decides the resolution). Returns counts per state. */
  function draw(canvas, frame) {
    const css = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const px = Math.max(100, Math.round((css.width || 480) * dpr));
    if (canvas.width !== px || canvas.height !== px) { canvas.width = px; canvas.height = px; }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, px, px);
    const counts = { solid: 0, liquid: 0, escaped: 0 };
    if (!frame) return counts;
    const [lx, ly] = frame.box;
    const margin = 0.03 * px;
    const scale = (px - 2 * margin) / Math.max(lx, ly);
    // lab y points up; canvas y points down
    ctx.setTransform(scale, 0, 0, -scale, margin, px - margin);
    ctx.lineWidth = 2 / scale;
    ctx.strokeStyle = "#1d2430";
    ctx.strokeRect(0, 0, lx, ly);
    const h = frame.side / 2;
    // escaped cubes last: they rest or bounce on top of the layer
    const orderIdx = [...frame.x.keys()].sort((a, b) => (frame.state[a] === "escaped") - (frame.state[b] === "escaped"));
    for (const i of orderIdx) {
      const st = frame.state[i];
      counts[st] = (counts[st] || 0) + 1;
      const c = Math.cos(frame.theta[i]), s = Math.sin(frame.theta[i]);
      const x = frame.x[i], y = frame.y[i];
      ctx.beginPath();
      ctx.moveTo(x + c * -h - s * -h, y + s * -h + c * -h);
      ctx.lineTo(x + c * h - s * -h, y + s * h + c * -h);
      ctx.lineTo(x + c * h - s * h, y + s * h + c * h);
      ctx.lineTo(x + c * -h - s * h, y + s * -h + c * h);
      ctx.closePath();
      ctx.fillStyle = COLOURS[st] || "#98a2b3";
      ctx.globalAlpha = st === "escaped" ? 0.9 : 0.75;
      ctx.fill();
      ctx.globalAlpha = 1;
      ctx.lineWidth = 0.6 / scale;
      ctx.strokeStyle = "#fff";
      ctx.stroke();
    }
    return counts;
  }

  return { draw, COLOURS };
})();
