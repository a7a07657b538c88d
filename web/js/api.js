// The server's answers, read one way across the page.

// A refusal's reason as the server gave it: its sentence, or a 422's fields, each
// with why (`label` names a field for the page: its path in the body by default;
// "" where the place of the message names it already).
export function reason(r, data, label = (field) => field) {
  const d = data && data.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) {
    return d.map((e) => {
      const field = (e.loc || []).slice(1).join(".");
      const name = field ? label(field) : "";
      return name ? `${name}: ${e.msg}` : e.msg;
    }).join("; ");
  }
  return `${r.status} ${r.statusText}`.trim();
}

// JSON out and in; a refusal thrown as an Error carrying its reason.
export async function api(method, path, body) {
  const r = await fetch(path, {
    method, headers: body ? { "content-type": "application/json" } : {},
    body: body ? JSON.stringify(body) : undefined,
  });
  const data = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error(reason(r, data));
  return data;
}
