"""Work on a recording in a `trep` tool's process of its own, beside the loop: a
comparison, a sweep, a video.  The console starts and watches them; they read the
recording's folder and write into it (deleted with it)."""
