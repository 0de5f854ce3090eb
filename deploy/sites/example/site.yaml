# An example site across three hosts. Generate its certificates and router configs with
#   intercept deploy certs --site deploy/sites/example/site.yaml --out /etc/intercept/tls   (on a safe machine)
#   intercept deploy routers --site deploy/sites/example/site.yaml                         (rewrites router-*.json5)
# then copy to each host: ca.crt, its router's and its services' .crt/.key files (never ca.key).
name: example
prefix: intercept
ca_name: intercept-example
tls_dir: /etc/intercept/tls
port: 7447
hosts:
  # The server's router is the hub: the other routers dial it (and redial when a link comes back).
  - {name: server, address: 10.0.0.2, manifest: server.yaml}
  - {name: camera-host, address: 10.0.0.11, manifest: camera-host.yaml, connect: [server]}
  - {name: robot-r1, address: 10.0.0.21, manifest: robot-r1.yaml, connect: [server]}
# Identities that run outside the manifests: an external alarm system and a person's `intercept` CLI.
external: [alarm-siren1, operator-admin]
