# Dream2Reward reward server. CPU by default; a CUDA base image by build argument:
#   docker build -t dream2reward .
#   docker build -t dream2reward:cuda --build-arg BASE=nvidia/cuda:12.4.1-runtime-ubuntu22.04 \
#                --build-arg CONSTRAINTS=constraints-cuda.txt .
#   docker run -p 50051:50051 -p 9464:9464 dream2reward
# The install step is the README's install command (tests/test_deploy.py keeps them equal).
ARG BASE=python:3.11-slim
FROM ${BASE}
ARG CONSTRAINTS=constraints.txt

RUN (command -v python3 >/dev/null && python3 -m venv --help >/dev/null) || \
    (apt-get update && apt-get install -y --no-install-recommends python3 python3-venv \
     && rm -rf /var/lib/apt/lists/*)
RUN useradd --create-home --uid 1000 d2r
WORKDIR /app
# Dependencies first, in a layer that editing the source does not invalidate: the install runs
# on the two project files and empty packages; the editable install points at the directories
# the source COPY below fills.
COPY constraints.txt constraints-cuda.txt pyproject.toml README.md ./
COPY client/pyproject.toml ./client/
RUN mkdir -p client/dream2reward_client server/dream2reward \
 && touch client/dream2reward_client/__init__.py server/dream2reward/__init__.py \
 && python3 -m venv .venv && .venv/bin/pip install -q -c ${CONSTRAINTS} -e ./client -e . \
 && chown -R d2r /app
COPY --chown=d2r client ./client
COPY --chown=d2r server ./server
USER d2r
ENV PATH=/app/.venv/bin:$PATH HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 \
    D2R_HOST=0.0.0.0 D2R_PORT=50051 D2R_METRICS_PORT=9464 D2R_METRICS_HOST=0.0.0.0
EXPOSE 50051 9464
# the check reads the server's D2R_* settings, so it follows its port and TLS (D2R_TLS_*; set
# D2R_HEALTHCHECK_CA / D2R_HEALTHCHECK_SERVER_NAME if the certificate is not self-signed)
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
  CMD python -m dream2reward.serving.healthcheck || exit 1
ENTRYPOINT ["d2r"]
CMD ["serve"]
