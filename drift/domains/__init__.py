"""Learning domains: worlds (systems that run episodes), their costs and plants."""
