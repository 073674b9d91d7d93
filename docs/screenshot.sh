#!/usr/bin/env bash
# Regenerate docs/replay.png: a screenshot of `pipeline.replay` in the Rerun web viewer, taken with
# headless Chromium (software WebGL via SwiftShader, no GPU needed), driven over the DevTools protocol.
#
# Needs: the project venv (rerun-sdk 0.41), Debian's `chromium` (apt-get install -y chromium) and node >= 20
# (for the built-in WebSocket, `--experimental-websocket`). Run from the repository root:
#   bash docs/screenshot.sh            # -> docs/replay.png
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=${OUT:-$ROOT/docs/replay.png}
WORK=${WORK:-/tmp/shot}
WEB_PORT=${WEB_PORT:-9090}
GRPC_PORT=${GRPC_PORT:-9877}
CDP_PORT=${CDP_PORT:-9222}
WAIT_S=${WAIT_S:-35}           # time for the viewer to load, stream and render (software GL is slow)
W=${W:-1600}
H=${H:-900}
mkdir -p "$WORK"
cd "$ROOT"
. .venv/bin/activate

# 1. A recording: 3 tasks at 6 kg, planned with toppra-torque, recorded to MCAP.
python -m pipeline.cli tasks --n 3 --seed 11 --payload 6 --out "$WORK/shot_tasks.json"
python -m pipeline.cli plan "$WORK/shot_tasks.json" --method toppra-torque --out "$WORK/shot.parquet" \
    --record "$WORK/shot_rec"

# 2. The replay (first recorded trajectory, t11-00000) as an .rrd, exactly as `replay()` logs it.
python -c "from pipeline.replay import replay; replay('$WORK/shot_rec/shot.mcap', save='$WORK/shot.rrd')"

# 3. A screenshot-only blueprint: replay's own layout, with the top/blueprint/selection panels hidden,
#    the time panel collapsed, and a fixed 3D camera. Loaded after the .rrd, it becomes the active blueprint.
python - "$WORK/shot_view.rbl" <<'EOF'
import sys
import rerun.blueprint as rrb
from pipeline.replay import APPLICATION_ID, TIMELINE, blueprint

bp = blueprint()
bp.top_panel = rrb.TopPanel(state="hidden")
bp.blueprint_panel = rrb.BlueprintPanel(state="hidden")
bp.selection_panel = rrb.SelectionPanel(state="hidden")
bp.time_panel = rrb.TimePanel(timeline=TIMELINE, state="collapsed")
view3d = bp.root_container.contents[0]
view3d.properties["EyeControls3D"] = rrb.EyeControls3D(
    kind="Orbital", position=(1.2, -1.05, 0.8), look_target=(0.3, 0.0, 0.3), eye_up=(0, 0, 1))
bp.save(APPLICATION_ID, sys.argv[1])
EOF

# 4. Serve the web viewer + gRPC proxy with the recording and blueprint.
RERUN_BIN=$(python -c "import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), 'rerun'))")
"$RERUN_BIN" --web-viewer --web-viewer-port "$WEB_PORT" --port "$GRPC_PORT" \
    "$WORK/shot.rrd" "$WORK/shot_view.rbl" >"$WORK/rerun.log" 2>&1 &
RERUN_PID=$!

# 5. Headless Chromium with software WebGL (ANGLE on SwiftShader) and a DevTools port.
UD=$(mktemp -d)
chromium --headless --no-sandbox --disable-gpu --use-angle=swiftshader --enable-unsafe-swiftshader \
    --disable-quic --no-first-run --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$UD" --window-size="$W,$H" --remote-debugging-port="$CDP_PORT" about:blank \
    >"$WORK/chromium.log" 2>&1 &
CHROME_PID=$!
trap 'kill $CHROME_PID $RERUN_PID 2>/dev/null || true; wait 2>/dev/null || true; rm -rf "$UD"' EXIT
sleep 3

# 6. Open the viewer, wait for it to render, park the mouse off the views, capture the page.
cat >"$WORK/cdp_shot.js" <<'EOF'
// node --experimental-websocket cdp_shot.js <cdp_port> <url> <out.png> <wait_s> <width> <height>
const [port, url, out, waitS, w, h] = process.argv.slice(2);
const fs = require('fs');
const sleep = ms => new Promise(r => setTimeout(r, ms));
(async () => {
  let targets;
  for (let i = 0; i < 50; i++) {
    try { targets = await (await fetch(`http://127.0.0.1:${port}/json/list`)).json(); break; }
    catch (e) { await sleep(200); }
  }
  const page = targets.find(t => t.type === 'page');
  const ws = new WebSocket(page.webSocketDebuggerUrl);
  await new Promise(r => ws.onopen = r);
  let id = 0; const pending = {};
  ws.onmessage = ev => { const m = JSON.parse(ev.data); if (m.id && pending[m.id]) { pending[m.id](m); delete pending[m.id]; } };
  const send = (method, params = {}) => new Promise(r => { const i = ++id; pending[i] = r; ws.send(JSON.stringify({ id: i, method, params })); });
  await send('Emulation.setDeviceMetricsOverride', { width: +w, height: +h, deviceScaleFactor: 1, mobile: false });
  await send('Page.enable');
  await send('Page.navigate', { url });
  await sleep(+waitS * 1000);
  await send('Input.dispatchMouseEvent', { type: 'mouseMoved', x: +w - 2, y: +h - 2, button: 'none' });
  await sleep(3000);
  const r = await send('Page.captureScreenshot', { format: 'png' });
  fs.writeFileSync(out, Buffer.from(r.result.data, 'base64'));
  console.log('wrote', out);
  ws.close(); process.exit(0);
})();
EOF
URL="http://127.0.0.1:$WEB_PORT/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A$GRPC_PORT%2Fproxy"
node --no-warnings --experimental-websocket "$WORK/cdp_shot.js" "$CDP_PORT" "$URL" "$WORK/raw.png" "$WAIT_S" "$W" "$H"

# 7. Shrink the PNG (palette quantisation) to keep the repository light.
python - "$WORK/raw.png" "$OUT" <<'EOF'
import sys
from PIL import Image
im = Image.open(sys.argv[1]).convert("RGB")
im.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(sys.argv[2], optimize=True)
print("wrote", sys.argv[2])
EOF
