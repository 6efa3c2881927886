"""Annotation editing without a browser: `editor.Editor` is the state machine behind the
Annotate page (current image, selection, drag, undo/redo, version checks against the store),
driven by unit tests as well as by the viser page in app/ui/annotate.py."""
