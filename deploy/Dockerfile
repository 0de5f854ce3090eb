# The intercept image: the project and its pinned dependencies. Build from the repository root:
#   docker build -f deploy/Dockerfile -t intercept:0.1.0 .
FROM python:3.11-slim
RUN useradd --system --create-home --uid 990 intercept
WORKDIR /opt/intercept
COPY pyproject.toml README.md ./
COPY schemas schemas
COPY services services
COPY sim sim
COPY deploy deploy
# One image for every host of the example site: the base install plus the server's console and recorder
# (a camera host or a robot computer needs only `pip install .`; see pyproject.toml's extras).
RUN pip install --no-cache-dir '.[console,recorder]' && mkdir -p /var/lib/intercept && chown intercept /var/lib/intercept
USER intercept
ENTRYPOINT ["intercept"]
