"""PI, split-range block, selectors and SRC structures (pure), and the per-tank SRC node."""
