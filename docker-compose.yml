# HighwayLLM deployment: Redis + the planning service behind nginx, with two optional profiles.
#
#   cp .env.example .env && edit .env           # at least HIGHWAYLLM_API_KEY
#   docker compose up -d                        # redis + planner (local llama.cpp in-process)
#                                               #   + proxy (nginx, port 8000) in front of it
#   docker compose up -d --scale planner=4      # four planner replicas behind the same proxy
#   docker compose --profile llm-server up -d   # + llama-cpp-python's OpenAI-compatible server,
#                                               #   llm-proxy in front of it, and planner-openai
#                                               #   (port 8001) pointed at the proxy
#   docker compose --profile llm-server up -d --scale llm-server=3   # a pool of three LLM servers
#   docker compose --profile experiment run --rm experiment   # Table I against the proxy
#
# docs/deployment.md shows the layout for N nodes.
# Required variables are written ${VAR:?message}: compose refuses to start without
# them (HIGHWAYLLM_API_KEY and REDIS_PASSWORD). Every HIGHWAYLLM_* variable set here is a field of service.settings.Settings
# (tests/test_compose.py checks it); the others only parameterise this file.
# Auth is on: the planning endpoints need header X-API-Key: $HIGHWAYLLM_API_KEY.

x-planner-image: &planner-image
  image: ${IMAGE:-highwayllm:latest}
  build:
    context: .
    dockerfile: Dockerfile

x-planner-env: &planner-env
  HIGHWAYLLM_API_KEY: ${HIGHWAYLLM_API_KEY:?set HIGHWAYLLM_API_KEY (see .env.example); the planner refuses unauthenticated deployments}
  # The cache's Redis needs a password: an entry written by anyone else is a miss at best.
  HIGHWAYLLM_REDIS_URL: redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD (see .env.example)}@redis:6379/0
  HIGHWAYLLM_CACHE_ENABLED: ${HIGHWAYLLM_CACHE_ENABLED:-true}
  HIGHWAYLLM_CACHE_TTL_S: ${HIGHWAYLLM_CACHE_TTL_S:-3600}
  HIGHWAYLLM_LLM_TIMEOUT_S: ${HIGHWAYLLM_LLM_TIMEOUT_S:-2.5}
  HIGHWAYLLM_LLM_THREADS: ${HIGHWAYLLM_LLM_THREADS:-2}
  HIGHWAYLLM_WORKER_THREADS: ${HIGHWAYLLM_WORKER_THREADS:-2}
  HIGHWAYLLM_TORCH_THREADS: ${HIGHWAYLLM_TORCH_THREADS:-1}
  HIGHWAYLLM_FAISS_THREADS: ${HIGHWAYLLM_FAISS_THREADS:-1}
  HIGHWAYLLM_MAX_BODY_BYTES: ${HIGHWAYLLM_MAX_BODY_BYTES:-65536}

services:
  redis:
    image: redis:7-alpine
    # A cache, not a store: no persistence, bounded memory, least-recently-used eviction.
    command: ["redis-server", "--save", "", "--appendonly", "no",
              "--maxmemory", "${REDIS_MAXMEMORY:-256mb}", "--maxmemory-policy", "allkeys-lru",
              "--requirepass", "${REDIS_PASSWORD:?set REDIS_PASSWORD (see .env.example)}"]
    environment:
      # redis-cli (the healthcheck) reads the password from here, not from its command line.
      REDISCLI_AUTH: ${REDIS_PASSWORD:?set REDIS_PASSWORD (see .env.example)}
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  planner:
    <<: *planner-image
    depends_on:
      redis:
        condition: service_healthy
    environment:
      <<: *planner-env
      HIGHWAYLLM_LLM_BACKEND: ${HIGHWAYLLM_LLM_BACKEND:-local}
    # uvicorn workers per replica, each with its own policy, KB and LLM (memory: docs/deployment.md).
    command: ["highwayllm", "serve", "--host", "0.0.0.0", "--port", "8000",
              "--workers", "${PLANNER_WORKERS:-1}"]
    # No host port: replicas (--scale planner=N) are reached through the proxy only.
    expose:
      - "8000"
    # The image's HEALTHCHECK polls /healthz; restart if the process dies.
    restart: unless-stopped

  proxy:
    image: nginx:1.27-alpine
    depends_on:
      planner:
        condition: service_healthy
    volumes:
      - ./deploy/nginx/planner.conf:/etc/nginx/conf.d/default.conf:ro
    ports:
      - "${PLANNER_PORT:-8000}:8080"
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8080/healthz"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  # --- profile llm-server: the same GGUF behind an OpenAI-compatible API ----------------
  llm-server:
    <<: *planner-image
    profiles: ["llm-server"]
    # service.llm.llama_server is llama_cpp.server with the load settings this project
    # needs (AMX extra buffers off: they crash on CPUs that advertise AMX without enabling
    # it); forced tool calling works with the GGUF's own chat template. One batch thread:
    # two made decoding crawl under contention. Without --model it serves the fine-tuned
    # model (the shipped adapter merged into the base, built into the image's model cache),
    # which planner-openai prompts in the style it was trained on.
    command: ["python", "-m", "service.llm.llama_server", "--model_alias", "${LLM_SERVER_MODEL:-smollm2}",
              "--n_threads", "${LLM_SERVER_THREADS:-1}", "--n_threads_batch", "${LLM_SERVER_THREADS:-1}",
              "--n_ctx", "${LLM_SERVER_CTX:-2048}",
              "--host", "0.0.0.0", "--port", "8080"]
    # Reached through llm-proxy on the compose network only; no port published, so it scales.
    expose:
      - "8080"
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/v1/models', timeout=2)"]
      interval: 10s
      timeout: 3s
      start_period: 30s
      retries: 5
    restart: unless-stopped

  llm-proxy:
    image: nginx:1.27-alpine
    profiles: ["llm-server"]
    depends_on:
      llm-server:
        condition: service_healthy
    volumes:
      - ./deploy/nginx/llm.conf:/etc/nginx/conf.d/default.conf:ro
    expose:
      - "8080"
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8080/v1/models"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  planner-openai:
    <<: *planner-image
    profiles: ["llm-server"]
    depends_on:
      redis:
        condition: service_healthy
      llm-proxy:
        condition: service_healthy
    environment:
      <<: *planner-env
      HIGHWAYLLM_LLM_BACKEND: openai
      HIGHWAYLLM_OPENAI_BASE_URL: http://llm-proxy:8080/v1
      HIGHWAYLLM_OPENAI_MODEL: ${LLM_SERVER_MODEL:-smollm2}
      HIGHWAYLLM_LLM_PROMPT_STYLE: fast
      # A second planner beside `planner`: its own cache namespace.
      HIGHWAYLLM_CACHE_PREFIX: highwayllm-openai
    ports:
      - "${PLANNER_OPENAI_PORT:-8001}:8000"
    restart: unless-stopped

  # --- profile experiment: the closed-loop experiment (Table I) against a planner --------
  experiment:
    <<: *planner-image
    profiles: ["experiment"]
    depends_on:
      proxy:
        condition: service_healthy
    environment:
      # The client's key (the same secret the planner checks); `--api-key` defaults to it.
      HIGHWAYLLM_API_KEY: ${HIGHWAYLLM_API_KEY:?set HIGHWAYLLM_API_KEY (see .env.example)}
    command: ["highwayllm", "experiment",
              "--service-url", "${EXPERIMENT_SERVICE_URL:-http://proxy:8080}",
              "--episodes", "${EXPERIMENT_EPISODES:-5}",
              "--out", "/data/out/experiment"]
    # The table, CSV/JSON and report land in a named volume; to get them on the host, mount a
    # folder that uid 10001 may write instead:  ... run --rm -v "$PWD/out:/data/out" experiment
    working_dir: /data/out
    volumes:
      - experiment-out:/data/out
    # A one-shot job: the image's HEALTHCHECK is for the service, not for it.
    healthcheck:
      disable: true

volumes:
  experiment-out:
