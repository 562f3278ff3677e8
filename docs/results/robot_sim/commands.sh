#!/usr/bin/env bash
# Issue 26: the runtime through the sim transport against dribble eval on 100 paired no-obstacle scenes (seeds 1000-1009).
cd "$(dirname "$0")/../../.."  # the repository root
mkdir -p docs/results/robot_sim
.venv/bin/dribble robot --transport sim --condition no_obstacle --first-seed 1000 --seeds 10 --trials 10 --out docs/results/robot_sim/runtime > docs/results/robot_sim/runtime.log 2>&1
.venv/bin/dribble eval --policy shipped-deployable --condition no_obstacle --first-seed 1000 --seeds 10 --trials 10 --out-of-view none --sim mujoco --num-envs 1 --out docs/results/robot_sim/eval > docs/results/robot_sim/eval.log 2>&1
