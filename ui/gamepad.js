// AeroTag pilot page: the browser's Gamepad API -> the station's stick link (ui/gamepad.py).
// Loaded once per page by the gamepad line's loader, which leaves {url, script} in window.__aerotagGamepad.
//
// Mode 2 on the standard mapping: left stick = throttle (up climbs) and yaw, right stick = pitch
// (up flies forward) and roll. Sent as x forward, y right, r yaw right in -1..1 and z throttle
// 0..1 (0.5 holds the altitude), at 25 Hz while any stick is off centre or a button is held.
// Released (all centred, no button), gamepad gone or page hidden: one stop message, then silence.
(() => {
  const cfg = window.__aerotagGamepad;
  if (!cfg || cfg.started) return;
  cfg.started = true;
  const PERIOD_MS = 40;
  const DEADZONE = 0.08; // worn sticks rest a few percent off centre
  let ws = null;
  let sending = false;
  let shown = "";
  let station = { state: "", message: "" };

  function show(state, text) {
    const el = document.querySelector("[data-aerotag=gamepad]");
    if (!el) return; // viser re-renders its panels: the next tick finds the new line
    const line = "Gamepad: " + text;
    if (shown === state + line && el.dataset.state === state) return;
    shown = state + line;
    el.dataset.state = state;
    const t = el.querySelector("[data-aerotag=gamepad-text]");
    if (t) t.textContent = line;
  }

  function connect() {
    ws = new WebSocket(cfg.url);
    ws.onmessage = (e) => {
      try {
        station = JSON.parse(e.data);
      } catch (_) {
        station = { state: "error", message: "unreadable reply" };
      }
    };
    ws.onclose = (e) => {
      ws = null;
      station = { state: "offline", message: "station unreachable (" + (e.reason || e.code) + ")" };
      if (e.code !== 1008) setTimeout(connect, 1000); // 1008: this page's key is no longer valid
    };
  }

  function send(msg) {
    if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg));
  }

  function stop(why) {
    if (sending) send({ t: "stop", why: why });
    sending = false;
  }

  function firstPad() {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    for (const g of pads) if (g && g.connected) return g;
    return null;
  }

  function axis(g, i) {
    const v = Number(g.axes[i]);
    if (!Number.isFinite(v) || Math.abs(v) < DEADZONE) return 0;
    return Math.max(-1, Math.min(1, v));
  }

  function tick() {
    if (document.visibilityState === "hidden") return;
    const g = firstPad();
    if (!g) {
      stop("gamepad disconnected");
      show("none", "none connected (press a button on it)");
      return;
    }
    const yaw = axis(g, 0), throttle = axis(g, 1), roll = axis(g, 2), pitch = axis(g, 3);
    const pressed = Array.from(g.buttons || []).some((b) => b && b.pressed);
    if (!yaw && !throttle && !roll && !pitch && !pressed) {
      stop("sticks released");
    } else {
      send({ t: "sticks", x: -pitch, y: roll, z: 0.5 - throttle / 2, r: yaw });
      sending = true;
    }
    if (station.state === "offline" || (sending && (station.state === "refused" || station.state === "error"))) {
      show(station.state, String(station.message));
    } else if (sending) {
      show("flying", g.id + ": flying by the sticks");
    } else {
      show("ready", g.id + ": ready (sticks centred: the vehicle holds)");
    }
  }

  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "hidden") {
      stop("page hidden");
      show("hidden", "page hidden: holding");
    }
  });
  window.addEventListener("pagehide", () => stop("page closed"));
  connect();
  setInterval(tick, PERIOD_MS);
})();
