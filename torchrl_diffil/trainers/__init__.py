"""Training loops: SAC source experts, the DIFF-IL epoch loop (paper Algorithm 1)."""
