// A GNU make plugin with one function: $(groundslam-exit CODE) makes make
// exit at once with CODE. GNU make itself exits 0, 1 or 2 whatever its
// recipes return, so without it `make map` could not hand on a stage's exit
// code (DESIGN.md, "The stage contract": 2 config, 3 bad input, 4
// unreliable). The top-level Makefile loads it once the build has
// made it; before that, a failed run exits 2 and its summary names the code.
#include <cstdio>
#include <cstdlib>

extern "C" {
#include <gnumake.h>
}

extern "C" {

int plugin_is_GPL_compatible;  // GNU make loads no plugin without this symbol

static char* groundslam_exit(const char*, unsigned int, char** argv) {
  std::fflush(stdout);
  std::fflush(stderr);
  std::exit(std::atoi(argv[0]));
}

// Called by make's `load` (the name is the file's base name + _gmk_setup).
int groundslam_make_exit_gmk_setup(const gmk_floc*) {
  gmk_add_function("groundslam-exit", groundslam_exit, 1, 1, GMK_FUNC_DEFAULT);
  return 1;
}

}  // extern "C"
