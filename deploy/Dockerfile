# The mrc image: every service is `mrc <subcommand>`. Build from the repository root:
#   docker build -f deploy/Dockerfile -t mrc .     (compose.yaml does this with `--build`)
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/mrc
# Dependencies first, so that editing the code does not reinstall them.
COPY pyproject.toml README.md ./
RUN mkdir -p schemas services mrc_cli \
    && pip install . \
    && pip uninstall -y mrc
COPY schemas ./schemas
COPY services ./services
COPY mrc_cli ./mrc_cli
RUN pip install --no-deps . \
    && useradd --create-home --uid 1000 mrc \
    && mkdir -p /data/runs /etc/mrc \
    && chown mrc:mrc /data/runs

USER mrc
WORKDIR /home/mrc
# Zenoh router port (the router service)
EXPOSE 7447/tcp
ENTRYPOINT ["mrc"]
CMD ["--help"]
