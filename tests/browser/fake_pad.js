// A fake "standard" gamepad: navigator.getGamepads is replaced before the page loads.
// Tests move it with window.__setPad(axes, pressedButtonIndices) or unplug it.
(() => {
  const pad = {
    id: "Fake pad (STANDARD GAMEPAD)", index: 0, connected: true, mapping: "standard",
    timestamp: 0, axes: [0, 0, 0, 0],
    buttons: Array.from({ length: 17 }, () => ({ pressed: false, touched: false, value: 0 })),
  };
  // A dual-rumble actuator that records every effect (window.__rumbles).
  window.__rumbles = [];
  pad.vibrationActuator = {
    type: "dual-rumble",
    effects: ["dual-rumble"],
    playEffect: (type, params) => {
      window.__rumbles.push({ type, ...params, t: performance.now() });
      return Promise.resolve("complete");
    },
    reset: () => Promise.resolve("complete"),
  };
  let plugged = true;
  navigator.getGamepads = () => (plugged ? [pad, null, null, null] : [null, null, null, null]);
  window.__setPad = (axes, pressed) => {
    pad.axes = axes.slice();
    pad.buttons.forEach((b, i) => { b.pressed = pressed.includes(i); b.value = b.pressed ? 1 : 0; });
    pad.timestamp = performance.now();
  };
  window.__unplug = () => { plugged = false; };
})();
