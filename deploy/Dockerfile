# syntax=docker/dockerfile:1
#
# One image for every service of deploy/compose.yaml (the compose file picks the command).
#
#   docker compose -f deploy/compose.yaml build
#   docker compose -f deploy/compose.yaml up
#
# UNTESTED HERE: Docker cannot run on the machine this file was written on, so this path has never been built.
# What is tested is the same deployment run as local processes by `mp up` (tests/test_launcher_up.py).
#
# The build context is the repository root (compose: `build: {context: .., dockerfile: deploy/Dockerfile}`).
# Only the folders the services need are copied; a .dockerignore at the root listing .venv/ and runs/ would
# also keep the context small.

FROM python:3.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl

WORKDIR /app

# Debian packages first (they change least): the list the Makefile installs on a workstation too.
COPY deploy/system-packages.txt deploy/install-system-packages.sh deploy/
RUN bash deploy/install-system-packages.sh deploy/system-packages.txt \
    && rm -rf /var/lib/apt/lists/*

# The pinned Python dependencies, in their own layer so code changes do not reinstall them.
COPY requirements.lock ./
RUN pip install -r requirements.lock

# The project, installed editable like `make setup` does, so that code finds models/ beside it.
COPY pyproject.toml ./
COPY common common
COPY services services
COPY models models
COPY deploy deploy
RUN pip install --no-deps -e .

# There is no git in the image: the recorder takes the code revision from here instead.
ARG MP_REVISION=unknown
ENV MP_REVISION=${MP_REVISION}

EXPOSE 7447
CMD ["mp", "--help"]
