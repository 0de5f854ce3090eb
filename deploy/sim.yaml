# The whole system on the simulator, on one machine: what `make run` starts.
# Every address is loopback. The simulator stands where the hardware would be: the robot on ARCOS/TCP
# (like MobileSim), the camera as an MJPEG IP camera over HTTP.
name: sim
bus:
  connect: ["tcp/127.0.0.1:7447"]
processes:
  - name: router
    run: [router, --listen, "tcp/127.0.0.1:7447"]
  - name: sim
    run: [sim, --world, paper, --connect, "tcp/127.0.0.1:7447"]
  # The robot's computer: bridge + localizer + navigator.
  - name: bridge-r1
    service: bridge
    id: r1
    config: {port: "socket://127.0.0.1:8101", model: p3dx}
  - name: localizer-r1
    service: localizer
    id: r1
    config: {map_file: sim/worlds/paper.map.yaml, model: p3dx}
  - name: navigator-r1
    service: navigator
    id: r1
    config: {map_file: sim/worlds/paper.map.yaml, model: p3dx}
  # The camera's host: grabber + detector.
  - name: camera-cam0
    service: camera
    id: cam0
    config: {source: "http://127.0.0.1:8180/cam/cam0.mjpg", max_rate_hz: 15.0}
  - name: detector-cam0
    service: detector
    id: cam0
    config: {robots: [r1]}
  # The server: mapping store + console.
  - name: mapstore
    service: mapstore
    id: main
    config: {db_path: var/sim/samples.db, robot_model: p3dx}
  - name: console
    service: console
    id: main
    config: {host: 127.0.0.1, port: 8080, map_file: sim/worlds/paper.map.yaml}
    announce: "console: http://127.0.0.1:8080/"
