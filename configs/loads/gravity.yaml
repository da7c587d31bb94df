# @package _global_
# Self-weight alone (the default, and what the theory and direct baselines assume).
effects:
  - {name: gravity}
