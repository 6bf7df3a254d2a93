# The embedded default as a site file: the simulated arena, exactly what `agentic-diffusion serve` runs with no
# site. `serve --site sites/sim.yaml` is the same as `serve --scenario scenario1 --seed 0`.
name: simulated arena
kind: sim
scenario: scenario1   # a scenario name (sim/scenarios/) or file; null = the generated arena
seed: 0
