"""Lightning callbacks: the members' early stopping and checkpoints, epoch lines, test figures, throughput timing."""
