# The server: the hub router, the mapping store, the console and the recorder.
name: server
bus:
  connect: ["tls/127.0.0.1:7447"]
  tls_dir: /etc/intercept/tls       # mapstore-main, console-main, recorder-main
processes:
  - name: router
    run: [router, --config, deploy/sites/example/router-server.json5]
    restart: always
  - name: mapstore
    service: mapstore
    id: main
    config: {db_path: /var/lib/intercept/samples.db, robot_model: p3dx}
  - name: console
    service: console
    id: main
    # The page itself has no login: serve it on loopback and reach it through an SSH tunnel or a
    # reverse proxy with authentication. Anything it publishes goes out as console-main.
    config: {host: 127.0.0.1, port: 8080, map_file: /etc/intercept/site.map.yaml}
    announce: "console: http://127.0.0.1:8080/ (on the server)"
  - name: recorder
    service: recorder
    id: main
    config: {out_dir: /var/lib/intercept/recordings}
