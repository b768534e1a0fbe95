# Dream2Reward reward server. CPU by default; the same install steps as the README.
#   docker build -t dream2reward .
#   docker run -p 50051:50051 -p 9090:9090 dream2reward
ARG BASE=python:3.11-slim
FROM ${BASE}

RUN useradd --create-home --uid 1000 d2r
WORKDIR /app
COPY constraints.txt pyproject.toml README.md ./
COPY client ./client
COPY server ./server
RUN python3 -m venv /app/.venv \
 && /app/.venv/bin/pip install --no-cache-dir -q -c constraints.txt ./client . \
 && chown -R d2r /app
USER d2r
ENV PATH=/app/.venv/bin:$PATH HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
ENTRYPOINT ["d2r"]
CMD ["score"]
