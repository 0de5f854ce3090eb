"""Deployment tooling: certificates, access-control and router configs for a site (`intercept deploy ...`)."""
