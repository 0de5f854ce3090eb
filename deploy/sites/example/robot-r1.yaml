# The robot's computer: the router, the ARCOS bridge on the serial port, the localizer and the navigator.
name: robot-r1
bus:
  connect: ["tls/127.0.0.1:7447"]
  tls_dir: /etc/intercept/tls       # bridge-r1, localizer-r1, navigator-r1
processes:
  - name: router
    run: [router, --config, deploy/sites/example/router-robot-r1.json5]
    restart: always
  - name: bridge-r1
    service: bridge
    id: r1
    config: {port: /dev/ttyUSB0, model: p3dx}
  - name: localizer-r1
    service: localizer
    id: r1
    config: {map_file: /etc/intercept/site.map.yaml, model: p3dx}
  - name: navigator-r1
    service: navigator
    id: r1
    config: {map_file: /etc/intercept/site.map.yaml, model: p3dx}
