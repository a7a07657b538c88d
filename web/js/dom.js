// Writes to the page that repaint only what changed.

// (a text node written with the same text is laid out and painted again)
export function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}
