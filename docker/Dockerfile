# The rallypoint runtime image: one image, every role (router, launcher, physics, vehicle,
# leader, dashboard) chosen by the command line.
FROM python:3.11-slim
WORKDIR /opt/rallypoint
COPY pyproject.toml README.md ./
COPY src ./src
COPY agents ./agents
COPY configs ./configs
RUN pip install --no-cache-dir -e .
# Processes find the router through the environment (see compose.yaml); the fleet is
# secure (mtls): certificates arrive as secrets under /run/secrets, never in the image.
ENV RALLYPOINT_MODE=client \
    RALLYPOINT_CONNECT=tls/router:7447
ENTRYPOINT ["rallypoint"]
CMD ["--help"]
