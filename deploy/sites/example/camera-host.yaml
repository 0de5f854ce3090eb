# Camera host: the router, the grabber and the detector of camera cam0. Run: intercept up <this file>
name: camera-host
bus:
  connect: ["tls/127.0.0.1:7447"]   # the local router, over mutual TLS like everyone else
  tls_dir: /etc/intercept/tls       # each service presents <service>-<id>.crt (camera-cam0, detector-cam0)
processes:
  - name: router
    run: [router, --config, deploy/sites/example/router-camera-host.json5]
    restart: always
  - name: camera-cam0
    service: camera
    id: cam0
    # JPEG between hosts: the console on the server receives these frames over the site link.
    config: {source: "http://10.0.1.50/mjpg/video.mjpg", max_rate_hz: 15.0, jpeg: true}
  - name: detector-cam0
    service: detector
    id: cam0
    config: {robots: [r1]}
