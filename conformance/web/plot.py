"""The live page's response-time plot: an SVG drawn here from the numbers (no library, no
script): the mean and the slowest answer per bucket of cases, and the profile's limit."""
from __future__ import annotations

import html

W, H, PAD_L, PAD_B, PAD_T, PAD_R = 640, 220, 48, 28, 12, 12


def response_plot(points, total_cases, limit_ms=None) -> str:
    """points: (first case, mean ms, slowest ms) per bucket, in case order."""
    if not points:
        return "<p class=small>no timed answers yet</p>"
    x_max = max(float(total_cases or 0), points[-1][0] + 1, 1.0)
    y_max = max(max(p[2] for p in points), (limit_ms or 0) * 1.1, 0.001) * 1.05
    sx = lambda x: PAD_L + (W - PAD_L - PAD_R) * x / x_max            # noqa: E731
    sy = lambda y: H - PAD_B - (H - PAD_B - PAD_T) * y / y_max          # noqa: E731

    def line(idx):
        return " ".join(f"{sx(p[0]):.1f},{sy(p[idx]):.1f}" for p in points)
    parts = [f'<svg class=plot id=rtplot xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" '
             f'width="{W}" height="{H}" role="img" aria-label="response time per case" '
             f'data-points="{len(points)}" data-last-case="{int(points[-1][0])}">',
             f'<rect x="{PAD_L}" y="{PAD_T}" width="{W - PAD_L - PAD_R}" height="{H - PAD_T - PAD_B}" '
             f'fill="#fafafa" stroke="#ccc"/>']
    for frac in (0, 0.5, 1):
        y = y_max * frac
        parts.append(f'<text x="{PAD_L - 4}" y="{sy(y) + 4:.1f}" text-anchor="end" font-size="10">'
                     f'{y:.3g}</text>')
    parts.append(f'<text x="{PAD_L}" y="{H - 8}" font-size="10">case 0</text>'
                 f'<text x="{W - PAD_R}" y="{H - 8}" font-size="10" text-anchor="end">'
                 f'{int(x_max):,}</text>'
                 f'<text x="4" y="{PAD_T + 8}" font-size="10">ms</text>')
    if limit_ms:
        parts.append(f'<line x1="{PAD_L}" x2="{W - PAD_R}" y1="{sy(limit_ms):.1f}" y2="{sy(limit_ms):.1f}" '
                     f'stroke="#c62828" stroke-dasharray="4 3"/><text x="{W - PAD_R - 2}" '
                     f'y="{sy(limit_ms) - 3:.1f}" font-size="10" fill="#c62828" text-anchor="end">'
                     f'limit {html.escape(f"{limit_ms:g}")} ms</text>')
    parts.append(f'<polyline fill="none" stroke="#90caf9" stroke-width="1" points="{line(2)}"/>'
                 f'<polyline fill="none" stroke="#1565c0" stroke-width="1.5" points="{line(1)}"/>'
                 f'<text x="{PAD_L + 6}" y="{PAD_T + 12}" font-size="10" fill="#1565c0">mean</text>'
                 f'<text x="{PAD_L + 40}" y="{PAD_T + 12}" font-size="10" fill="#5c9bd6">slowest</text>'
                 '</svg>')
    return "".join(parts)
