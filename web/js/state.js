import { PAGE_HEADER } from "./protocol.js";

// The page's one shared state (window.trep: for the browser tests and curious
// operators), and the few things every panel reads of it.
export const $ = (id) => document.getElementById(id);
export const state = { ws: null, seq: 0, sent: new Map(), rtt: [], ages: [], me: null, hello: null,
                last: null, presets: {}, viserPort: null, driver: null, eventsSeen: 0,
                overruns: [], modes: null };
window.trep = state; // for the browser tests and for curious operators

// Every request of this page says which page it is (the hello's `you`): the event log
// names its operator ("link: … (by Ada)"), not "api".
const fetchOf = window.fetch.bind(window);
window.fetch = (input, init = {}) => {
  if (state.me === null) return fetchOf(input, init);
  const headers = new Headers(init.headers || {});
  headers.set(PAGE_HEADER, String(state.me));
  return fetchOf(input, { ...init, headers });
};

// The link's round trip in s (0: none), with its jitter where the worst case counts.
export const roundTrip = (msg, jitter = false) => {
  const l = msg && msg.link;
  return l ? l.up_s + l.down_s + (jitter ? l.jitter_s : 0) : 0;
};
export const links3 = () => !!state.hello && state.hello.links_u === 3;
export const joints = () => (links3() ? ["u1", "u2", "u3", "l1", "l2"] : ["u1", "u2", "l1", "l2"]);

// The page's socket: false where it is not open (the caller then goes by HTTP).
export function send(obj) {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) { state.ws.send(JSON.stringify(obj)); return true; }
  return false;
}

export function pushWindow(arr, v, n) { arr.push(v); if (arr.length > n) arr.shift(); }
export function pct(arr, q) {
  if (!arr.length) return NaN;
  const a = [...arr].sort((x, y) => x - y);
  return a[Math.min(a.length - 1, Math.floor(q * a.length))];
}
