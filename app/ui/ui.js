// hazardnav's additions to the viser page. The gateway (app/ui/gateway.py) adds this script to
// viser's client page; viser itself is left as it is.
//
// Text and number fields commit when the operator presses Enter or leaves the field, not on
// every keystroke: viser sends each keystroke to the server, so typing 9999 into the image-id
// field opened images 9, 99 and 999 on the way, and "2.7" opened image 27. The keystrokes'
// input events are held back from React (the field still shows what is typed) and one input
// event is replayed on Enter or blur, which React's onChange then sees with the whole value.
(function () {
  "use strict";
  const COMMIT = "__hazardnavCommit";
  const FIELDS = ".mantine-NumberInput-root, .mantine-TextInput-root, .mantine-Textarea-root";
  const dirty = new WeakSet();

  // Signing in with a name: the gateway turns a login link's `&operator=NAME` into a
  // short-lived cookie; move it into the annotator name the server reads from this browser's
  // localStorage (app/ui/server.py, AUTHOR_KEY, under viser's "viser-user:" key prefix), then
  // drop the cookie. A browser test pins both the prefix and the flow.
  const OPERATOR_COOKIE = "hazardnav_operator_" + (location.port || "80") + "=";
  for (const part of document.cookie.split("; ")) {
    if (!part.startsWith(OPERATOR_COOKIE)) continue;
    const name = decodeURIComponent(part.slice(OPERATOR_COOKIE.length)).trim();
    try {
      if (name) localStorage.setItem("viser-user:hazardnav.author", name);
    } catch (err) {
      console.error("hazardnav: could not store the operator name", err);
    }
    document.cookie = OPERATOR_COOKIE + "; Path=/; Max-Age=0; SameSite=Strict";
  }

  function isField(t) {
    if (!(t instanceof HTMLInputElement || t instanceof HTMLTextAreaElement)) return false;
    if (t.readOnly || t.disabled) return false;
    return t.closest(FIELDS) !== null;
  }

  function commit(t) {
    if (!dirty.has(t)) return;
    dirty.delete(t);
    const ev = new Event("input", { bubbles: true });
    ev[COMMIT] = true;
    t.dispatchEvent(ev);
  }

  window.addEventListener(
    "input",
    (e) => {
      if (e[COMMIT] || !isField(e.target)) return;
      dirty.add(e.target);
      e.stopImmediatePropagation();
    },
    true,
  );
  window.addEventListener(
    "keydown",
    (e) => {
      if (e.key !== "Enter" || !isField(e.target)) return;
      if (e.target instanceof HTMLTextAreaElement) return; // Enter is a new line there
      commit(e.target);
    },
    true,
  );
  // Leaving a field: commit BEFORE focus moves. On blur, react-number-format (under Mantine's
  // NumberInput) re-formats from the value its last render saw, so a value replayed in the
  // same focus change was put back (0.05 typed, 0.5 kept). Tab's keydown and the pointerdown
  // of a click elsewhere come first, as events of their own, so React has re-rendered with the
  // typed value by the time the field blurs. "change" and "blur" remain as a fallback.
  window.addEventListener(
    "keydown",
    (e) => {
      if (e.key === "Tab" && isField(e.target)) commit(e.target);
    },
    true,
  );
  window.addEventListener(
    "pointerdown",
    (e) => {
      const active = document.activeElement;
      if (active && active !== e.target && isField(active)) commit(active);
    },
    true,
  );
  for (const type of ["change", "blur"]) {
    window.addEventListener(
      type,
      (e) => {
        if (isField(e.target)) commit(e.target);
      },
      true,
    );
  }

  // viser labels every input (<label for=uuid>), but its text fields carry another id (one
  // Mantine made up), so the label names nothing: give such a field the id its label points
  // at (screen readers, and `get_by_label` in the tests, then find it by its label).
  function linkLabels() {
    for (const label of document.querySelectorAll("label[for]")) {
      const id = label.htmlFor;
      if (!id || document.getElementById(id)) continue;
      const row = label.closest(".mantine-Flex-root") || label.parentElement?.parentElement;
      const input = row && row.querySelector("input, textarea");
      if (input) input.id = id;
    }
  }
  new MutationObserver(linkLabels).observe(document.documentElement, {
    childList: true,
    subtree: true,
  });
})();
