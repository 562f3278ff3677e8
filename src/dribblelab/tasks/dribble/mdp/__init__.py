"""MDP terms of the dribbling task: one module per kind, as in mjlab's velocity task."""
