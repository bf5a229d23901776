// The spectator page's WebSocket off the main thread (a module Web Worker, built to
// /static/spectator_worker.js): the Connection (Hello, a Ping a second, decoding with the
// connection's SnapshotHistory, reconnecting) lives here, as the performer page's does in
// performer_worker.js. Why: on a slow renderer (headless Chromium's software GL) a frame
// can take the main thread for seconds; the Pings then went out late and the Pongs were
// read late (6-10 s round trips under load), and the server saw a stalled reader. Here
// they are sent and read on time whatever the frames cost; the page gets each message
// with its arrival time.
//
//   page -> worker
//     {t: "start", url, playerName, token}   connect (a spectator's Hello)
//     {t: "stop"}                            say Bye and close for good
//   worker -> page
//     {t: "net", state, detail}              the connection's state (connection.js onState)
//     {t: "msg", msg, at, rtt}               a decoded message; `at` [s] its arrival,
//                                            performance.timeOrigin-based; `rtt` [ms] of a
//                                            Pong, measured here, else null
//     {t: "error", message}                  a frame that did not decode

import { Connection, clientNow } from "./connection.js";

/** @type {Connection | null} */
let connection = null;

const post = (/** @type {any} */ msg) => postMessage(msg);
const arrival = () => (performance.timeOrigin + performance.now()) / 1000;

/** @param {{t: string, [k: string]: any}} msg */
function receive(msg) {
  switch (msg.t) {
    case "start":
      connection?.stop();
      connection = new Connection(msg.url, {
        playerName: msg.playerName,
        token: msg.token,
        handlers: {
          onState: (state, detail) => post({ t: "net", state, detail }),
          onMessage: (m) => {
            const rtt = m.t === "Pong" ? (clientNow() - m.client_time) * 1000 : null;
            post({ t: "msg", msg: m, at: arrival(), rtt });
          },
          onError: (err) => post({ t: "error", message: err.message }),
        },
      });
      connection.start();
      return;
    case "stop":
      connection?.stop();
      return;
    default:
      return;
  }
}

onmessage = (e) => receive(e.data);
