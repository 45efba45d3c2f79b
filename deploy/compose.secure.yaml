# The secure variant for docker compose, laid over compose.yaml: the router with the
# credentials and access-control list of router-secure.json5, each service logged in as the
# user of its name (the ACL lets each put only its own topics). `mrc up --secure` does the
# same with local processes.
#   mrc secrets --config deploy/router-secure.json5      (writes deploy/secrets/)
#   docker compose -f deploy/compose.yaml -f deploy/compose.secure.yaml up --build
# The router container reads secrets/passwords.txt as uid 1000 (the image's user `mrc`);
# compose itself reads secrets/credentials.env, and each service takes its password from it
# (MRC_PASSWORD_<USER>, the variable `mrc secrets` writes for every user of the ACL).

x-mrc-credentials: &credentials
  env_file: [./secrets/credentials.env]

services:
  router:
    command:
      - router
      - --listen
      - tcp/0.0.0.0:7447
      - --config
      - /etc/mrc/router/router-secure.json5
      - --rt-priority
      - "${MRC_RT_PRIORITY:-0}"
    working_dir: /etc/mrc/router  # the config names its password file relative to here
    volumes:
      - ./router-secure.json5:/etc/mrc/router/router-secure.json5:ro
      - ./secrets/passwords.txt:/etc/mrc/router/secrets/passwords.txt:ro

  recorder:
    <<: *credentials
    environment: {MRC_USER: recorder}

  safety:
    <<: *credentials
    environment: {MRC_USER: safety}

  simulator:
    <<: *credentials
    environment: {MRC_USER: simulator}

  controller:
    <<: *credentials
    environment: {MRC_USER: controller}

  stick:
    <<: *credentials
    environment: {MRC_USER: stick}

  view:                           # the Foxglove view only reads: the read-only user
    <<: *credentials
    environment: {MRC_USER: monitor}
