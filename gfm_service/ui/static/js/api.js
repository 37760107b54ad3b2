// The API client of the console: bearer token from sessionStorage (this tab only), JSON
// errors surfaced as the API words them, server-sent events read with fetch (EventSource
// cannot send an Authorization header).

const TOKEN_KEY = "gfm.token";

export const token = {
  get: () => sessionStorage.getItem(TOKEN_KEY) || "",
  set: (value) => sessionStorage.setItem(TOKEN_KEY, value),
  clear: () => sessionStorage.removeItem(TOKEN_KEY),
};

/** An error response: `code` and `message` exactly as in the API's {"error": {...}} body. */
export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

function headers(extra = {}) {
  const t = token.get();
  return t ? { ...extra, Authorization: `Bearer ${t}` } : extra;
}

async function raise(res) {
  let code = `http_${res.status}`;
  let message = res.statusText || "request failed";
  try {
    const body = await res.json();
    if (body && body.error) ({ code, message } = body.error);
  } catch {
    // not JSON: keep the status line
  }
  throw new ApiError(res.status, code, message);
}

/** fetch(path) with the token; rejects with ApiError on a non-2xx answer. */
export async function request(method, path, { json, form, signal } = {}) {
  const init = { method, headers: headers(), signal };
  if (json !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(json);
  } else if (form !== undefined) {
    init.body = form;
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (err) {
    if (err.name === "AbortError") throw err;
    throw new ApiError(0, "network_error", `the server could not be reached (${err.message})`);
  }
  if (!res.ok) await raise(res);
  return res;
}

export const get = async (path, opts) => (await request("GET", path, opts)).json();
export const put = async (path, json) => (await request("PUT", path, { json })).json();
export const post = async (path, json) => (await request("POST", path, { json })).json();
export const postForm = async (path, form) => (await request("POST", path, { form })).json();
export const blob = async (path, opts) => (await request("GET", path, opts)).blob();

/**
 * Read a text/event-stream; calls onEvent(kind, data) per event until the stream ends
 * or `signal` aborts. Resolves when the server closes the stream.
 */
export async function events(path, onEvent, signal) {
  const res = await request("GET", path, { signal });
  const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value;
    let cut;
    while ((cut = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, cut);
      buffer = buffer.slice(cut + 2);
      let kind = "message";
      const data = [];
      for (const line of block.split("\n")) {
        if (line.startsWith("event:")) kind = line.slice(6).trim();
        else if (line.startsWith("data:")) data.push(line.slice(5).trim());
      }
      if (data.length) onEvent(kind, JSON.parse(data.join("\n")));
    }
  }
}

/** `promise`'s value, or null when the token lacks the scope (403): parts of a page a weaker token may not see. */
export const unlessForbidden = (promise) => promise.catch((err) => {
  if (err instanceof ApiError && err.status === 403) return null;
  throw err;
});
