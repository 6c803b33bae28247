// The Catch2 runner; kept alone in its own translation unit because it is slow to compile.
#define CATCH_CONFIG_MAIN
#include <catch2/catch.hpp>
