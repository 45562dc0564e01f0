// AeroTag video, painted off the page's main thread (ui/video_link.py).
// Loaded once per page by the video line's loader, which leaves {url} in window.__aerotagVideo.
//
// Without a GPU every 3D frame holds the page's main thread (software WebGL read back in the
// compositor's commit), and an <img> set from there waits for it. Here a Web Worker reads the
// station's JPEGs from the video link's websocket, decodes them (createImageBitmap) and hands them
// to an OffscreenCanvas (bitmaprenderer: no copy, unlike a 2D drawImage, which cost the main thread
// more) whose placeholder sits where the video is: the compositor shows the
// worker's frames without the main thread. Until the worker has drawn, and whenever its link is
// down, the viser image (the station keeps it current then) is the video.
//
// Each painted frame is announced as a DOM event "aerotag-video-frame" {seq, made, painted}
// (wall-clock ms, stamped in the worker: made = the bytes arrived, painted = the worker's first
// animation frame after the drawing was committed), for the frame probe of the browser tests and
// the latency benchmark.
(() => {
  const cfg = window.__aerotagVideo;
  if (!cfg || cfg.started) return;
  cfg.started = true;
  if (typeof Worker === "undefined" || typeof OffscreenCanvas === "undefined" ||
      typeof createImageBitmap === "undefined" ||
      !HTMLCanvasElement.prototype.transferControlToOffscreen) {
    cfg.state = "unsupported"; // the viser image stays the video
    return;
  }

  function workerMain() {
    let url = "", ws = null, canvas = null, ctx = null;
    let latest = null, busy = false, shown = null, drawing = false, visible = false; // shown: the size last drawn
    const wall = () => performance.timeOrigin + performance.now();

    function seqOf(b) { // the frame number in the JPEG's COM segment (ui/overlay.encode_jpeg)
      if (b.length < 6 || b[2] !== 0xFF || b[3] !== 0xFE) return -1;
      const len = (b[4] << 8) | b[5];
      const m = /seq=(-?\d+)/.exec(new TextDecoder().decode(b.subarray(6, Math.min(b.length, 4 + len))));
      return m ? +m[1] : -1;
    }

    function connect() {
      ws = new WebSocket(url);
      ws.binaryType = "arraybuffer";
      ws.onmessage = (e) => {
        if (typeof e.data === "string") return;
        latest = { buf: e.data, made: wall() }; // newest wins: a frame not yet drawn is dropped
        pump();
      };
      ws.onclose = (e) => {
        ws = null;
        latest = null;
        drawing = false;
        postMessage({ t: "closed", code: e.code, reason: e.reason });
        if (e.code !== 1008) setTimeout(connect, 1000); // 1008: this page's key is no longer valid
      };
    }

    function paint(f) {
      const bmp = f.bmp;
      if (!ws || ws.readyState !== WebSocket.OPEN) { // decoded after the link went down: the viser image is the video now
        bmp.close();
        return;
      }
      if (canvas.width !== bmp.width || canvas.height !== bmp.height) {
        canvas.width = bmp.width;
        canvas.height = bmp.height;
      }
      ctx.transferFromImageBitmap(bmp); // no copy; committed at the end of this task
      shown = { width: bmp.width, height: bmp.height };
      if (!drawing) {
        drawing = true;
        if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ t: "drawing" }));
        postMessage({ t: "drawing" });
      }
      // the commit is on screen by the next animation frame
      if (visible && f.seq >= 0) requestAnimationFrame(() => postMessage({ t: "frame", seq: f.seq, made: f.made, painted: wall() }));
    }

    async function pump() {
      if (busy || !latest || !ctx) return;
      busy = true;
      const f = latest;
      latest = null;
      try {
        f.seq = seqOf(new Uint8Array(f.buf, 0, Math.min(f.buf.byteLength, 96)));
        f.bmp = await createImageBitmap(new Blob([f.buf], { type: "image/jpeg" }));
        paint(f);
      } catch (err) {
        // an undecodable frame: the next one replaces it
      }
      busy = false;
      pump();
    }

    onmessage = (e) => {
      const m = e.data;
      if (m.t === "connect") {
        url = m.url;
        connect();
      } else if (m.t === "canvas") { // a new placeholder (viser re-rendered the panel): draw there now
        canvas = m.canvas;
        ctx = canvas.getContext("bitmaprenderer");
        if (shown) { // its picture went to the old canvas: the next frame fills this one
          canvas.width = shown.width;
          canvas.height = shown.height;
        }
        pump();
      } else if (m.t === "visible") {
        visible = m.visible;
      }
    };
  }

  const worker = new Worker(URL.createObjectURL(
    new Blob(["(" + workerMain.toString() + ")()"], { type: "text/javascript" })));
  let canvas = null;
  let drawing = false;

  function show() {
    const on = drawing && canvas !== null && canvas.isConnected;
    if (canvas) canvas.style.display = on ? "block" : "none";
    worker.postMessage({ t: "visible", visible: on });
  }

  function place() {
    const box = document.querySelector("[data-aerotag=video-live]");
    if (!box) return; // viser re-renders its panels: the next tick finds the new line
    if (canvas && canvas.isConnected && box.contains(canvas)) return;
    canvas = document.createElement("canvas");
    canvas.dataset.aerotag = "video-canvas";
    canvas.style.cssText = "width:100%;height:auto;display:none";
    box.appendChild(canvas);
    const off = canvas.transferControlToOffscreen();
    worker.postMessage({ t: "canvas", canvas: off }, [off]);
    show();
  }

  worker.onmessage = (e) => {
    const m = e.data;
    if (m.t === "frame") {
      window.dispatchEvent(new CustomEvent("aerotag-video-frame", { detail: m }));
    } else if (m.t === "drawing") {
      drawing = true;
      cfg.state = "drawing";
      show();
    } else if (m.t === "closed") {
      drawing = false;
      cfg.state = "closed " + m.code;
      show();
    }
  };
  cfg.state = "connecting";
  place();
  worker.postMessage({ t: "connect", url: cfg.url });
  setInterval(place, 250);
})();
