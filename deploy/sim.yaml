# The whole system on the simulator, on one machine: what `make run` starts.
name: sim
bus:
  connect: ["tcp/127.0.0.1:7447"]
processes:
  - name: router
    run: [router, --listen, "tcp/127.0.0.1:7447"]
  - name: sim
    run: [sim, --world, paper, --connect, "tcp/127.0.0.1:7447"]
    announce: "simulated camera: http://127.0.0.1:8180/cam/cam0.mjpg  robot r1: socket://127.0.0.1:8101"
