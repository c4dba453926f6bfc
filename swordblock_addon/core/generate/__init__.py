"""Generated data: the sparring session, attacker strikes and attacks synthesised for mocap."""
