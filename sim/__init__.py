"""The simulated site: robots (ARCOS over TCP, like MobileSim), cameras (MJPEG over HTTP) and ground truth."""
