#!/usr/bin/env bash
# Issue 26: the runtime through the sim transport against dribble eval, 30 no-obstacle scenes (seeds 1000-1002).
cd "$(dirname "$0")/../../.."  # the repository root
.venv/bin/dribble robot --transport sim --condition no_obstacle --first-seed 1000 --seeds 3 --trials 10 --out docs/results/robot_sim/drift1 > docs/results/robot_sim/drift1.log 2>&1
.venv/bin/dribble robot --transport sim --condition no_obstacle --first-seed 1000 --seeds 3 --trials 10 --odom-drift 0 --out docs/results/robot_sim/drift0 > docs/results/robot_sim/drift0.log 2>&1
.venv/bin/dribble eval --policy shipped-deployable --condition no_obstacle --first-seed 1000 --seeds 3 --trials 10 --out-of-view none --sim mujoco --num-envs 1 --out docs/results/robot_sim/eval > docs/results/robot_sim/eval.log 2>&1
.venv/bin/dribble robot --transport sim --condition no_obstacle --first-seed 1000 --seeds 3 --trials 10 --odom-drift 0 --no-clamp --out docs/results/robot_sim/drift0_noclamp
