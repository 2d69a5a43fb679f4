# TaskNPoint Studio: one image for the API server and the workers.
#   docker build -t tasknpoint-studio .
#   docker run -p 127.0.0.1:8000:8000 -v studio-data:/data tasknpoint-studio
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    STUDIO_DATA_DIR=/data \
    MUJOCO_GL=egl

RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 libegl1 ffmpeg curl \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml constraints.txt ./
COPY app ./app
COPY worker ./worker
COPY skills ./skills
COPY storage ./storage
RUN pip install --no-cache-dir --upgrade pip \
 && pip install --no-cache-dir torch==2.13.0 \
 && pip install --no-cache-dir -c constraints.txt . \
 && pip install --no-cache-dir --no-deps mjlab==1.6.0

VOLUME /data
EXPOSE 8000
# In a container the API must listen on all interfaces; publish the port on 127.0.0.1 only
# (see docker-compose.yml) unless you put a TLS proxy in front.
CMD ["studio", "serve", "--host", "0.0.0.0", "--workers", "0"]
