#!/usr/bin/env bash
# Regenerate the README figures docs/fig2_phase_portrait.png, docs/fig3_tracking.png and
# docs/fig4_estimate.png from the paper's scenarios (Fig. 2: 1500 s open loop; Figs. 3, 4: 60 s
# closed loop), with the same plotting code `report` uses on a recording
# (friction_control.recording.figures.figures_from_columns).
#
# Source of the data:
#   FIGURES_FROM=simulate (default) - the offline lockstep loop, simulate(); no ROS needed.
#   FIGURES_FROM=run                - a lockstep recording of the real nodes,
#                                     `python -m friction_control run SCENARIO --out X.mcap`,
#                                     then `report X.mcap`. Lockstep runs give the same samples
#                                     as simulate(), so the figures are the same.
# Usage: docs/make_figures.sh [PYTHON]   (default: python3; e.g. /work/venv-probe/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-${PYTHON:-python3}}"
FROM="${FIGURES_FROM:-simulate}"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

if [ "$FROM" = run ]; then
  export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
  "$PY" -m friction_control run config/paper_fig2_open_loop.yaml --out "$TMP/fig2.mcap"
  "$PY" -m friction_control report "$TMP/fig2.mcap" --out "$TMP/fig2" --kind open_loop
  "$PY" -m friction_control run config/paper_fig3_full_state.yaml --duration 60 \
    --out "$TMP/fig3.mcap"
  "$PY" -m friction_control report "$TMP/fig3.mcap" --out "$TMP/fig3" --kind closed_loop
else
  "$PY" - "$TMP" <<'PYEOF'
import sys

from friction_control.recording.figures import figures_from_columns
from friction_control.sim.scenario import Scenario
from friction_control.sim.simulation import simulate

out = sys.argv[1]
fig2 = simulate(Scenario.from_file('config/paper_fig2_open_loop.yaml'), duration=1500.0)
figures_from_columns(fig2, f'{out}/fig2', kind='open_loop')
fig3 = simulate(Scenario.from_file('config/paper_fig3_full_state.yaml'), duration=60.0)
figures_from_columns(fig3, f'{out}/fig3', kind='closed_loop')
PYEOF
fi
cp "$TMP/fig2/fig2_phase_portrait.png" docs/
cp "$TMP/fig3/fig3_tracking.png" "$TMP/fig3/fig4_estimate.png" docs/
ls -l docs/fig2_phase_portrait.png docs/fig3_tracking.png docs/fig4_estimate.png
