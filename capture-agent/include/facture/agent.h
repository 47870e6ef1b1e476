/* agent.h: the capture agent's job publishing — `facture-capture import`
 * and `facture-capture watch`, and the import step of `facture run`.
 *
 * A capture folder (DESIGN.md 2) becomes one fit_tile job per tile:
 *   job id     "<painting>.<tile>"  (the painting id from painting.json)
 *   inputs     painting.json, dome.lp, dome.json and truth/synth.json when
 *              present, flat-model.bin (the flat-field model, below) or
 *              flat/<file> (the flat-field set), tiles/<tile>/<file>
 * with each file's size and SHA-256 (docs/protocol.md §7).  Before the
 * SUBMIT, BLOB_HAVE asks which blobs the coordinator lacks and only those
 * are uploaded, so shared files (dome.lp, the flat set) go up once per
 * capture and a second run uploads nothing.  The SUBMIT is answered after
 * the coordinator's durable commit: 201 new, 208 already stored — either
 * way the tile is safe and the agent may forget it.
 *
 * Crash and re-run: a SUBMIT is idempotent (same id, same content), a
 * partial upload resumes from the coordinator's offset, and file digests
 * are remembered in STATE_DIR/digests (path, size, mtime -> SHA-256) so a
 * resumed import does not re-read 720 MB per tile.  Running import again on
 * the same folder submits nothing new (every tile answers 208).
 *
 * The flat-field model: when flat/ holds one image per light, the agent
 * builds the capture's flat-field model once (fct_flat_build, all cores,
 * the tile size of the tile's first photograph and the "input" of the
 * params), keeps it in STATE_DIR/flat-models/<key>.bin (key: SHA-256 of
 * the flats' names and digests, the tile size and the input colour) and
 * lists that file as flat-model.bin instead of the flats, so no worker
 * fetches 90 flats or decodes them.  Should the build fail (a damaged
 * flat, a flat of another size), it logs why and lists the flats, so the
 * jobs fail on the workers with the decoder's message as they always did.
 *
 * A tile is complete when it holds as many images as dome.lp has lines;
 * watch also waits until the tile's files have not changed (size, mtime)
 * for stable_ms.  Each SUBMIT outcome is logged as an event line
 *   "SUBMIT job=<id> status=<201|208|...>"
 * which the integration tests' checker reads.
 */
#ifndef FACTURE_AGENT_H
#define FACTURE_AGENT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/log.h"

#ifdef __cplusplus
extern "C"
{
#endif

  typedef struct
  {
    const char *endpoint;        /* coordinator, default tcp://127.0.0.1:5570 */
    const char *key_path;        /* our CURVE .key (role agent), or NULL: loopback only */
    const char *server_key_path; /* the coordinator's .pub, with key_path */
    void *zmq_ctx;               /* NULL: a context of its own */
    const fct_log_t *log;        /* NULL: stderr at info */
    const char *collection;      /* may be NULL */
    int priority;                /* 0..9; -1: 5 */
    const char *params_json;     /* fit options for every tile (docs/fit.md); NULL: "{}" */
    const char *state_dir;       /* NULL: CAPTURE/.facture-agent */
    int timeout_ms;              /* per request try; 0: 5000 */
    int tries;                   /* tries per request or transfer; 0: 12 (rides over a restart) */
    int upload_streams;          /* a tile's blobs uploaded on this many links at once
                                    (1..FCT_AGENT_MAX_STREAMS); 0: FCT_AGENT_STREAMS */
    bool no_flat_model;          /* list the flats in every job instead of the flat-field
                                    model built once here (docs/farm.md, "The flat-field
                                    model") */
    /* watch */
    int stable_ms;    /* 0: 2000 */
    int poll_ms;      /* 0: 500 */
    int stop_fd;      /* readable = stop; -1: never */
    int idle_exit_ms; /* watch returns after this long with every tile submitted and
                         nothing new; 0: never */
  } fct_agent_opts_t;

#define FCT_AGENT_STREAMS 3
#define FCT_AGENT_MAX_STREAMS 8

  void fct_agent_opts_default (fct_agent_opts_t *opts);

  typedef struct
  {
    size_t tiles_seen, tiles_submitted, tiles_new, tiles_already, tiles_failed;
    size_t blobs_uploaded, blobs_present;
    uint64_t bytes_uploaded, bytes_hashed;
  } fct_agent_stats_t;

  /* Submits every tile of the capture.  Returns 0 when every tile was
   * stored (201/208); -1 when any tile failed (the others are still
   * submitted; *err names the first failure and the stats count them) or
   * the capture itself is unusable (no painting.json, bad dome.lp). */
  int fct_agent_import (const char *capture, const fct_agent_opts_t *opts, fct_agent_stats_t *stats,
                        fct_err_t *err);

  /* Watches a capture folder being written and submits each tile once it
   * is complete and stable.  Returns 0 when stopped (stop_fd, idle_exit_ms). */
  int fct_agent_watch (const char *capture, const fct_agent_opts_t *opts, fct_agent_stats_t *stats,
                       fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
