// Calls to the /v1 API with the key kept in this browser, and file downloads.

const KEY_ITEM = "cef-api-key";

export const apiKey = {
  get: () => localStorage.getItem(KEY_ITEM) || "",
  set: (value) => localStorage.setItem(KEY_ITEM, value.trim()),
  clear: () => localStorage.removeItem(KEY_ITEM),
};

/** A refused call: HTTP status and the API's `detail` list of {field, message, allowed}. */
export class ApiError extends Error {
  constructor(status, detail) {
    super(detail.map((d) => (d.field ? `${d.field}: ${d.message}` : d.message)).join("; "));
    this.status = status;
    this.detail = detail;
  }
}

/** fetch() with the key; rejects with ApiError unless 2xx. `body` is sent as given (a JSON string). */
export async function call(path, { method = "GET", body } = {}) {
  const headers = {};
  const key = apiKey.get();
  if (key) headers.Authorization = `Bearer ${key}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, { method, headers, body });
  } catch (err) {
    throw new ApiError(0, [{ field: "", message: `the service does not answer (${err.message})`, allowed: null }]);
  }
  if (!response.ok) {
    let detail;
    try {
      detail = (await response.json()).detail;
    } catch {
      detail = null;
    }
    if (!Array.isArray(detail)) detail = [{ field: "", message: `HTTP ${response.status} ${response.statusText}`, allowed: null }];
    if (response.status === 401) document.dispatchEvent(new CustomEvent("cef:unauthorized", { detail }));
    throw new ApiError(response.status, detail);
  }
  return response;
}

export const getJSON = async (path) => (await call(path)).json();

export const postJSON = async (path, body) =>
  (await call(path, { method: "POST", body: body === undefined ? undefined : body })).json();

function filenameOf(response, fallback) {
  const disposition = response.headers.get("Content-Disposition") || "";
  const match = /filename="([^"]+)"/.exec(disposition);
  return match ? match[1] : fallback;
}

/** Fetch `path` with the key and save it as a file; resolves to {name, blob, response}. */
export async function download(path, fallbackName) {
  const response = await call(path);
  const blob = await response.blob();
  const name = filenameOf(response, fallbackName);
  const url = URL.createObjectURL(blob);
  const link = document.createElement("a");
  link.href = url;
  link.download = name;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60_000);
  return { name, blob, response };
}
