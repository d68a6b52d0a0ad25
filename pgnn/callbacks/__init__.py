"""Lightning callbacks: λ schedules, test figures, throughput timing."""
