"""MonteRoom: 3D room layout from one image (planes -> corners -> polygon proposals -> MCTS)."""
