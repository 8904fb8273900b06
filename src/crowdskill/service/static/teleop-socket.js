// The teleoperation socket, in a worker of its own: every frame is answered at once with
// the page's latest command, so that drawing (a 3-D view rendered in software, a busy
// page) never slows the control loop. The page posts {start: {url, token, seed?}} and, whenever
// the keys or a gamepad change, {command: [...]} or {stop: true}; {pause: bool},
// {speed: 0.1..1}, {time_scale: 0.1..1} (slow motion), {undo: seconds} and {target:
// [pose]} (a drag or a headset's controller puts the handle there) for the assisted
// controls; frames and the final answer come back to it as they arrive.
let ws = null, command = [0, 0, 0, 0, 0, 0], stop = false, pause = false, speed = 1, undo = 0;
let timeScale = 1, target = null;
onmessage = ev => {
  const m = ev.data;
  if (m.command) command = m.command;
  if (m.stop) stop = true;
  if (m.pause !== undefined) pause = m.pause;   // held until the page lifts it
  if (m.speed !== undefined) speed = m.speed;
  if (m.undo) undo = m.undo;                    // seconds, sent once
  if (m.target) target = m.target;              // the latest pose, sent once
  if (m.time_scale !== undefined) timeScale = m.time_scale;
  if (m.start) {
    if (ws) ws.close();
    stop = pause = false;
    undo = 0; target = null;
    ws = new WebSocket(m.start.url);
    // the token never in the URL; a start number where the mentor gave one
    ws.onopen = () => ws.send(JSON.stringify(
      m.start.seed === undefined ? {token: m.start.token} : {token: m.start.token, seed: m.start.seed}));
    ws.onmessage = e => {
      const f = JSON.parse(e.data);
      if (!f.error && !f.done) {
        const reply = stop ? {stop: true} : undo ? {undo, pause} : {command, speed, pause};
        reply.time_scale = timeScale;
        if (target && !undo && !stop) reply.target = target;
        undo = 0; target = null;
        ws.send(JSON.stringify(reply));
      }
      postMessage(f);
    };
    ws.onclose = e => postMessage({closed: e.reason || String(e.code)});
  }
};
