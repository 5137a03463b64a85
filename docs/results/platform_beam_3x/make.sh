#!/usr/bin/env bash
# The tables of this folder (README.md), from the project root's results/ folders.
set -u
cd "$(dirname "$0")/../../.."
for C in eval harder perturbed stochastic; do
  M=success_rate,fall_rate,timeout_rate,progress_m_mean,distance_m_mean,cvar_cost,cvar_cost_timeout_charged,cvar_impact_force,torque_p95,route.heading_abs_deg
  [ $C = stochastic ] && M=$M,training_return.finsler_cost_mean,training_return.finsler_cost_cvar
  "${PYTHON:-python}" scripts/compare.py results/platform_beam/{ppo,firl}/seed*/$C results/platform_beam_3x/platform_beam/{ppo,firl}/seed*/$C \
    --baseline "ppo [iteration=100]" --sweep iteration --metrics $M --out docs/results/platform_beam_3x/$C > /dev/null || exit 1
  rm -f docs/results/platform_beam_3x/$C/*.png
done
