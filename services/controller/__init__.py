"""Controller service: linearised MPC-CBF in ProxSuite, classic-MPC baseline, fail-safe stop."""
