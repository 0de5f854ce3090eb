"""intercept's services: each `services/<name>/` is a pure core plus a thin bus adapter."""
